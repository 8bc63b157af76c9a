"""A Python-hosted fake GigE camera whose Line0 hangs on the simulated TTL wire."""

from __future__ import annotations

import pathlib

import pytest

pytest.importorskip("gi", reason="PyGObject is not installed")
aravis_backend = pytest.importorskip(
    "acquisition.cameras.aravis_backend", reason="Aravis 0.8 typelib (gir1.2-aravis-0.8) is absent",
    exc_type=ImportError,
)
psutil = pytest.importorskip("psutil")

from acquisition.cameras.aravis_fake import FakeCameraProcess, FakeCameraSpec  # noqa: E402
from acquisition.cameras.protocol import (  # noqa: E402
    CameraSettings,
    FrameStatus,
    PixelFormat,
    TriggerMode,
    TriggerSource,
)
from trigger.observe import Pulse  # noqa: E402
from trigger.ttl_wire import TtlWirePublisher  # noqa: E402

pytestmark = pytest.mark.system

ADDRESS = "127.0.0.8"  # deploy/loopback-cameras.sh adds 127.0.0.2..9; the backend tests use 2..6
TRIGGERED = CameraSettings(
    width=320, height=240, pixel_format=PixelFormat.MONO8, exposure_us=10000.0,
    trigger_mode=TriggerMode.ON, trigger_source=TriggerSource.LINE0, n_buffers=16,
    packet_size=8192,
)  # fmt: skip


def test_each_pulse_on_the_wire_exposes_one_frame(tmp_path: pathlib.Path) -> None:
    if ADDRESS not in {a.address for a in psutil.net_if_addrs().get("lo", [])}:
        pytest.fail(f"loopback address {ADDRESS} is absent: run deploy/loopback-cameras.sh add (as root)")
    pulses = 8
    with TtlWirePublisher(f"ipc://{tmp_path}/wire") as wire:
        fake = FakeCameraProcess(FakeCameraSpec(ADDRESS, "OMS-WIRE-1", ttl_wire=wire.endpoint))
        fake.start()
        camera = None
        try:
            assert wire.wait_for_subscribers(1, 10.0)
            camera = aravis_backend.AravisBackend(interfaces=("GigEVision",)).open("OMS-WIRE-1")
            camera.configure(TRIGGERED)
            camera.start()
            frame_ids = []
            for k in range(pulses):
                wire.publish(Pulse(k, k * 33_333_333))
                with camera.fetch(5.0) as frame:  # one frame per pulse: the next pulse waits for it
                    assert frame.status is FrameStatus.COMPLETE
                    frame_ids.append(frame.frame_id)
            assert camera.try_fetch(0.3) is None  # no pulse, no frame
        finally:
            if camera is not None:
                camera.close()
            fake.stop()
    assert len(frame_ids) == pulses and frame_ids == list(range(frame_ids[0], frame_ids[0] + pulses))
