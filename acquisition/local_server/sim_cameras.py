"""The local-server daemon's cameras on a simulated rig: a sim studio on the host's pulse
source, showing the rig's pattern or the seeded scene rendered ahead from each camera's
calibrated viewpoint (what ``oms demo`` runs)."""

from __future__ import annotations

import logging
import re
import time

from acquisition.cameras.protocol import CameraBackend
from acquisition.rig_model import RigFile

log = logging.getLogger(__name__)


def sim_backend_for(rig: RigFile, host: str, pulses) -> CameraBackend:
    """A sim studio with the host's cameras (serials ``SIM-NNNN``) on the given pulse source."""
    from acquisition.cameras.sim import SimBackend
    from acquisition.cameras.sim_device import SimDeviceModel

    cameras = rig.cameras_on(host)
    numbers = []
    for camera in cameras:
        match = re.fullmatch(r"SIM-(\d{4})", camera.serial)
        if match is None:
            raise ValueError(f"{rig.path}: sim camera {camera.name!r} has serial {camera.serial!r}; expected 'SIM-NNNN'")
        numbers.append(int(match.group(1)))
    s = cameras[0].settings
    source = rendered_source_for(rig, host, numbers)
    return SimBackend(max(numbers), bus=pulses, source=source,
                      model=SimDeviceModel(sensor_width=s.width, sensor_height=s.height))


def rendered_source_for(rig: RigFile, host: str, numbers: list[int]):
    """The host's views of the seeded scene, rendered ahead (None where the cameras show the pattern).

    Every process that renders one ``scene_seed`` and ``scene_frames`` shows the same animal
    from its own cameras' viewpoints (the rig's calibration), and the same seed gives the
    ground truth (``acquisition.studio.simulate_scene``)."""
    cameras = rig.cameras_on(host)
    kinds = {c.source.value for c in cameras if c.source is not None}
    if kinds != {"render"}:
        if len(kinds) > 1:
            raise ValueError(f"{rig.path}: host {host!r} mixes sim sources {sorted(kinds)}; one per host")
        return None
    scenes = {(c.scene_seed, c.scene_frames) for c in cameras}
    if len(scenes) != 1:
        raise ValueError(f"{rig.path}: host {host!r} renders different scenes (scene_seed, scene_frames) "
                         f"{sorted(scenes)}; one scene per studio")
    if rig.calibration is None:
        raise ValueError(f"{rig.path}: sim cameras with source = \"render\" need the rig's calibration "
                         "(their viewpoints): set 'calibration'")
    from acquisition.studio import PrerenderedFrameSource, simulate_scene
    from inference.geometry import Rig
    from inference.geometry.calibration_file import load_calibration

    calibration = Rig(load_calibration(rig.calibration))
    missing = [c.name for c in cameras if c.name not in calibration.names]
    if missing:
        raise ValueError(f"{rig.path}: sim camera(s) {', '.join(missing)} not in the calibration {rig.calibration}")
    for c in cameras:
        size = calibration[c.name].size
        if (c.settings.width, c.settings.height) != tuple(size):
            raise ValueError(f"{rig.path}: sim camera {c.name!r} is {c.settings.width}x{c.settings.height} but "
                             f"its calibration is {size[0]}x{size[1]}: rendered frames need the calibrated size")
    seed, n_frames = scenes.pop()
    started = time.monotonic()
    source = PrerenderedFrameSource(simulate_scene(n_frames, seed=seed), calibration,
                                    {n - 1: c.name for n, c in zip(numbers, cameras, strict=True)},
                                    cameras[0].settings.pixel_format)
    log.info("%s: rendered %d frames of scene %d for %d cameras in %.1f s", host, n_frames, seed,
             len(cameras), time.monotonic() - started)
    return source
