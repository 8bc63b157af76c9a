"""A simulated studio on one machine: the ``RIG.toml`` and ``calibration.toml`` of ``oms sim rig``.

Every host is this machine (``127.0.0.1``) with its own ring-buffer folder under the
output folder; the global server's endpoints get free TCP ports on loopback (picked when
the file is written: another program may take one before the studio starts, and then
binding fails with the port named). Cameras are ``cam_1``.. (serials ``SIM-0001``.., the
sim backend's), in contiguous blocks per host as on the paper's rig (62 cameras on 6
hosts: 11, 11, 10, 10, 10, 10). The trigger is owned by the first host; the pulses reach
every host's cameras over the simulated TTL wire (``[trigger] wire``). A serial trigger
(``agilent33120a``, ``triggerbox``) is an emulator on a pseudo-terminal that
``oms trigger emulate --link DIR/trigger.pty`` makes reachable at the port the rig names.
"""

from __future__ import annotations

import os
import pathlib
import socket
from contextlib import ExitStack
from dataclasses import dataclass

from acquisition.rig_model import RigFile, SimSource, TriggerDevice
from acquisition.rigfile import load_rig_file
from acquisition.studio.render import scaled_rig
from inference.geometry.studio_rig import studio_rig

RIG_NAME = "RIG.toml"
CALIBRATION_NAME = "calibration.toml"
TRIGGER_LINK_NAME = "trigger.pty"
WIRE_NAME = "ttl-wire"
MAX_IPC_PATH = 100  # sockaddr_un holds 108 bytes; longer folders put the wire on TCP


@dataclass(frozen=True)
class SimRigFiles:
    rig_path: pathlib.Path
    calibration_path: pathlib.Path
    rig: RigFile  # the rig as load_rig_file reads it back
    trigger_link: pathlib.Path | None  # where the serial emulator's pty must be linked


def host_names(hosts: int) -> list[str]:
    return [f"local{i + 1}" for i in range(hosts)]


def camera_blocks(cameras: int, hosts: int) -> list[range]:
    """Contiguous 0-based camera indices per host, sizes differing by at most one."""
    base, extra = divmod(cameras, hosts)
    blocks, start = [], 0
    for h in range(hosts):
        size = base + (h < extra)
        blocks.append(range(start, start + size))
        start += size
    return blocks


def free_tcp_ports(count: int) -> list[int]:
    """``count`` distinct ports free on loopback now (all held open until all are picked)."""
    with ExitStack() as stack:
        ports = []
        for _ in range(count):
            sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            sock.bind(("127.0.0.1", 0))
            ports.append(sock.getsockname()[1])
        return ports


def _quoted(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def sim_rig_toml(
    out: pathlib.Path,
    cameras: int,
    hosts: int,
    *,
    source: SimSource,
    trigger: TriggerDevice,
    scene_seed: int,
    ports: list[int],
    rate_hz: float = 30.0,
    image_size: tuple[int, int] | None = None,
    scene_frames: int | None = None,
) -> str:
    """The text of the rig file (``ports``: control, telemetry, pose stream and maybe the wire)."""
    wire_ipc = f"ipc://{out / WIRE_NAME}"
    wire = wire_ipc if len(wire_ipc) <= MAX_IPC_PATH else f"tcp://127.0.0.1:{ports[3]}"
    names = host_names(hosts)
    volume = out / "volume"
    lines = [
        "# A simulated studio on one machine, written by 'oms sim rig' (docs/rig.md).",
        f"# {cameras} sim cameras on {hosts} local servers, all on 127.0.0.1.",
    ]
    if trigger is not TriggerDevice.SIM:
        lines += [
            "# The trigger is an emulator: start it first, with its output on the TTL wire:",
            f"#   oms trigger emulate --device {trigger.value} --link {out / TRIGGER_LINK_NAME} --wire {wire}",
        ]
    lines += [
        "",
        f"calibration = {_quoted(CALIBRATION_NAME)}",
        "",
        "[defaults.camera]",
        'backend = "sim"',
        f"source = {_quoted(source.value)}",
        f"scene_seed = {scene_seed}",
    ]
    if scene_frames is not None:
        lines.append(f"scene_frames = {scene_frames}")
    if image_size is not None:
        lines += [f"width = {image_size[0]}", f"height = {image_size[1]}"]
    lines.append("")
    for name in names:
        lines += ["[[host]]", f"name = {_quoted(name)}", 'address = "127.0.0.1"', f"volume = {_quoted(str(volume / name))}", ""]
    for name, block in zip(names, camera_blocks(cameras, hosts), strict=True):
        for i in block:
            lines += ["[[camera]]", f'name = "cam_{i + 1}"', f'serial = "SIM-{i + 1:04d}"', f"host = {_quoted(name)}", ""]
    lines += ["[trigger]", f"device = {_quoted(trigger.value)}", f"host = {_quoted(names[0])}"]
    if trigger is not TriggerDevice.SIM:
        lines.append(f"port = {_quoted(str(out / TRIGGER_LINK_NAME))}")
    lines += [f"wire = {_quoted(wire)}", f"rate_hz = {float(rate_hz)!r}", ""]
    lines += ["[storage]", f"volume = {_quoted(str(volume))}", 'encoding = "raw"', ""]
    lines += [
        "[endpoints]",
        f'control = "tcp://127.0.0.1:{ports[0]}"',
        f'telemetry = "tcp://127.0.0.1:{ports[1]}"',
        f'pose_stream = "tcp://127.0.0.1:{ports[2]}"',
        "",
    ]
    return "\n".join(lines)


def write_sim_rig(
    out: str | os.PathLike[str],
    cameras: int,
    hosts: int,
    *,
    source: SimSource = SimSource.PATTERN,
    trigger: TriggerDevice = TriggerDevice.SIM,
    scene_seed: int = 0,
    force: bool = False,
    rate_hz: float = 30.0,
    downscale: int = 1,
    scene_frames: int | None = None,
) -> SimRigFiles:
    """Write ``out/RIG.toml`` and ``out/calibration.toml``, and read the rig back.

    ``downscale`` shrinks the studio's 1280 x 1024 cameras that many times (the calibration
    and the cameras' ``width``/``height`` together); ``scene_frames`` is how many frames of
    the scene a rendering host renders ahead."""
    if not isinstance(cameras, int) or cameras < 2:
        raise ValueError(f"cameras must be an integer >= 2, got {cameras!r}")
    if not isinstance(hosts, int) or not 1 <= hosts <= cameras:
        raise ValueError(f"hosts must be an integer from 1 to the number of cameras ({cameras}), got {hosts!r}")
    if scene_seed < 0:
        raise ValueError(f"scene_seed must be >= 0, got {scene_seed!r}")
    if isinstance(downscale, bool) or not isinstance(downscale, int) or downscale < 1:
        raise ValueError(f"downscale must be an integer >= 1, got {downscale!r}")
    out = pathlib.Path(out).absolute()
    rig_path, calibration_path = out / RIG_NAME, out / CALIBRATION_NAME
    existing = [str(p) for p in (rig_path, calibration_path) if p.exists()]
    if existing and not force:
        verb = "exists" if len(existing) == 1 else "exist"
        raise FileExistsError(f"{' and '.join(existing)} already {verb}; pass --force to overwrite")
    out.mkdir(parents=True, exist_ok=True)
    for name in host_names(hosts):
        (out / "volume" / name).mkdir(parents=True, exist_ok=True)
    calibration = scaled_rig(studio_rig(cameras), downscale)
    text = sim_rig_toml(
        out, cameras, hosts, source=source, trigger=trigger, scene_seed=scene_seed, ports=free_tcp_ports(4),
        rate_hz=rate_hz, image_size=None if downscale == 1 else tuple(calibration[0].size),
        scene_frames=scene_frames,
    )
    calibration.save(calibration_path)
    rig_path.write_text(text)
    rig = load_rig_file(rig_path)
    link = None if trigger is TriggerDevice.SIM else out / TRIGGER_LINK_NAME
    return SimRigFiles(rig_path, calibration_path, rig, link)
