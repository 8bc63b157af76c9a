"""The rendered scene drives the simulated cameras: pulse k exposes scene frame k."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.cameras.protocol import CameraSettings
from acquisition.cameras.sim import SimBackend
from acquisition.studio import RenderedFrameSource, StudioRenderer, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.geometry.studio_rig import studio_rig
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

SETTLE_NS = 200_000_000


@pytest.mark.system
def test_triggered_sim_camera_delivers_the_rendered_frames() -> None:
    rig = scaled_rig(studio_rig(2), 8)
    scene = simulate_scene(5, seed=1)
    source = RenderedFrameSource(scene, rig, "Mono8")
    bus = SimulatedTriggerBus(clock="manual")
    try:
        bus.configure(TriggerConfig(rate_hz=30.0))
        backend = SimBackend(2, bus=bus, source=source, clock_seed=None)
        camera = backend.open("cam_2")
        try:
            camera.configure(
                CameraSettings(width=160, height=128, exposure_us=2000.0, n_buffers=16)
            )
            camera.start()
            bus.arm()
            bus.start()
            bus.advance(3)
            bus.advance_time_ns(SETTLE_NS)
            reference = StudioRenderer(rig, scene.enclosure, noise_seed=scene.seed)
            for k in range(3):
                with camera.fetch(1.0) as frame:
                    np.testing.assert_array_equal(frame.pixels, reference.render(scene, 1, k))
            camera.stop()
        finally:
            camera.close()
    finally:
        bus.close()
