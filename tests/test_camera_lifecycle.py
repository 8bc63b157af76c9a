"""The shared camera path on the simulated studio: what BaseCamera guarantees every backend.

Reopen after loss while other cameras stream, an unwired Line0 said at start, one
import to grab a frame, fetch timeouts that are numbers, health across faults, the
frame-id accounting of ``health()``, and a pulse source that is not the sim bus.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time

import pytest
from sim_studio_helpers import SETTINGS, SMALL_MODEL, manual_studio, started

from acquisition.cameras.base_camera import match_device
from acquisition.cameras.health import FrameAccounting
from acquisition.cameras.protocol import (
    CameraError,
    DeviceInfo,
    DeviceLost,
    FrameStatus,
    TriggerMode,
)
from acquisition.cameras.sim import SimBackend
from trigger.observe import Listeners, Pulse, Subscription


def test_one_import_opens_a_camera_and_grabs_a_frame() -> None:
    import acquisition.cameras as cameras

    backend = cameras.create_backend("sim", n_cameras=1, model=SMALL_MODEL)
    camera = backend.open("SIM-0001")
    camera.configure(dataclasses.replace(SETTINGS, trigger_mode=cameras.TriggerMode.OFF, frame_rate_hz=50.0))
    camera.start()
    with camera.fetch(timeout_s=5.0) as frame:
        assert frame.pixels.shape == (SETTINGS.height, SETTINGS.width)
    assert isinstance(camera.health(), cameras.CameraHealth)
    backend.close()  # closes the camera too
    with pytest.raises(cameras.CameraError):
        camera.fetch(0.0)
    for name in ("Camera", "CameraBackend", "CameraSettings", "Frame", "FrameReleased", "backend_names"):
        assert name in cameras.__all__


def test_starting_a_triggered_camera_with_an_unwired_line0_says_how_to_wire_it() -> None:
    camera = SimBackend(1, model=SMALL_MODEL).open("cam_1")
    try:
        camera.configure(SETTINGS)
        with pytest.raises(CameraError, match=(
            r"^sim camera SIM-0001 \(cam_1\): cannot start: TriggerSource Line0 is not wired to a "
            r"trigger: open the camera through SimBackend\(bus=\.\.\.\) with a pulse source \(a "
            r"SimulatedTriggerBus, or anything with subscribe\(listener\)\), or configure "
            r"trigger_mode=TriggerMode\.OFF to free-run$"
        )):
            camera.start()
        camera.configure(dataclasses.replace(SETTINGS, trigger_mode=TriggerMode.OFF))
        camera.start()  # free-run needs no wire
    finally:
        camera.close()


@pytest.mark.parametrize("timeout_s", [math.inf, math.nan, -1.0])
def test_a_fetch_timeout_must_be_a_finite_number(timeout_s: float) -> None:
    with manual_studio() as (_bus, backend):
        camera = started(backend, "cam_1")
        with pytest.raises(ValueError, match=(
            rf"^sim camera SIM-0001 \(cam_1\): fetch timeout_s must be a finite number >= 0, got {timeout_s!r}$"
        )):
            camera.try_fetch(timeout_s)
        camera.close()


def test_a_lost_camera_is_found_and_reopened_while_the_others_stream() -> None:
    with manual_studio(n_cameras=3) as (bus, backend):
        cameras = {key: started(backend, key) for key in ("cam_1", "cam_2", "cam_3")}
        bus.arm()
        bus.start()
        bus.advance(1)
        backend.unplug("cam_2")
        with pytest.raises(DeviceLost, match=r"^sim camera SIM-0002 \(cam_2\) is disconnected: cannot fetch; close and reopen it$"):
            cameras["cam_2"].try_fetch(0.0)
        cameras["cam_2"].close()
        assert "SIM-0002" not in [info.serial for info in backend.discover()]
        bus.advance(2)  # the others go on streaming
        backend.plug_in("cam_2")
        cameras["cam_2"] = started(backend, "cam_2")
        bus.advance(2)
        bus.advance_time_ns(20_000_000)  # the last exposure's transfer
        got = {key: [] for key in cameras}
        for key, camera in cameras.items():
            while (frame := camera.try_fetch(0.0)) is not None:
                with frame:
                    got[key].append(frame.frame_id)
        assert got["cam_1"] == got["cam_3"] == [1, 2, 3, 4, 5]
        assert len(got["cam_2"]) == 2  # the reopened camera streams again
        assert cameras["cam_1"].health().frames_lost == 0
        for camera in cameras.values():
            camera.close()


def test_closing_a_camera_whose_device_close_raises_still_frees_its_serial(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    backend = SimBackend(1, model=SMALL_MODEL)
    camera = backend.open("cam_1")

    def broken(state: object) -> None:
        raise RuntimeError("device close failed")

    monkeypatch.setattr(camera, "_device_close", broken)
    with pytest.raises(RuntimeError, match=r"^device close failed$"):
        camera.close()
    backend.open("cam_1").close()  # not "already open"


def test_a_user_id_two_devices_carry_names_both_serials() -> None:
    found = [
        DeviceInfo("x", "A1", "m", user_id="ring-3"),
        DeviceInfo("x", "B2", "m", user_id="ring-3"),
        DeviceInfo("x", "C3", "m", user_id="ring-4"),
    ]
    with pytest.raises(CameraError, match=(
        r"^x backend: user id 'ring-3' is carried by 2 devices \(serials A1, B2\); give each "
        r"camera its own DeviceUserID or open it by serial$"
    )):
        match_device(found, "ring-3", "x")
    assert match_device(found, "ring-4", "x") is found[2]
    serial_named_like = [*found, DeviceInfo("x", "ring-3", "m")]
    assert match_device(serial_named_like, "ring-3", "x") is serial_named_like[3]  # a serial wins
    assert match_device(found, "nobody", "x") is None


def test_frame_accounting_counts_gaps_across_the_16_bit_wrap_and_forgives_late_frames() -> None:
    accounting = FrameAccounting()
    for frame_id in (65533, 65534, 2, 1, 1, 4):  # 65535 lost, 1 late, 1 duplicated, 3 lost
        accounting.record(frame_id, FrameStatus.COMPLETE, 0)
    assert (accounting.delivered, accounting.lost) == (6, 2)
    accounting.start_acquisition()  # a restart is no gap
    accounting.record(1, FrameStatus.INCOMPLETE, 5)
    assert (accounting.lost, accounting.incomplete, accounting.last_frame_id) == (2, 1, 1)


class WireReceiver:
    """Any pulse source with subscribe(listener) -> Subscription: what the TTL wire offers."""

    def __init__(self) -> None:
        self.listeners: Listeners[Pulse] = Listeners("test wire")

    def subscribe(self, listener: object) -> Subscription:
        return self.listeners.subscribe(listener)  # type: ignore[arg-type]


def test_a_sim_camera_takes_any_pulse_source_with_subscribe() -> None:
    wire = WireReceiver()
    backend = SimBackend(1, bus=wire, model=SMALL_MODEL, clock_seed=None)
    camera = backend.open("cam_1")
    try:
        camera.configure(SETTINGS)
        camera.start()
        assert len(wire.listeners) == 1
        wire.listeners.emit(Pulse(0, time.monotonic_ns()))
        with camera.fetch(5.0) as frame:
            assert frame.frame_id == 1
    finally:
        camera.close()
    assert len(wire.listeners) == 0  # closing the camera closed its subscription


def test_one_implausible_frame_id_is_not_counted_as_thousands_of_lost_frames() -> None:
    # a stale id 65401 between frames 1 and 2, 33 ms apart (seen from a restarted fake camera)
    accounting = FrameAccounting()
    for k, frame_id in enumerate((1, 65401, 2, 3, 5)):
        accounting.record(frame_id, FrameStatus.COMPLETE if k != 1 else FrameStatus.INCOMPLETE, k * 33_000_000)
    assert (accounting.delivered, accounting.lost, accounting.incomplete) == (5, 1, 1)  # only 4 is lost
    # a counter that really jumps (a device reset to 40000) re-anchors, then counts afresh
    accounting = FrameAccounting()
    for k, frame_id in enumerate((1, 2, 40_000, 40_001, 40_003)):
        accounting.record(frame_id, FrameStatus.COMPLETE, k * 33_000_000)
    assert accounting.lost == 1  # 40002; the jump itself is no loss
    # a long outage is believed: 300 frames in 10 s is well within what a camera counts
    accounting = FrameAccounting()
    accounting.record(1, FrameStatus.COMPLETE, 0)
    accounting.record(302, FrameStatus.COMPLETE, 10_000_000_000)
    assert accounting.lost == 300


def test_health_from_another_thread_waits_at_most_one_slice_of_a_waiting_fetch(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A fetch re-takes the camera lock between its slices; Python's locks are not fair, so
    without the turnstile a health read waited many slices (86 ms median at 5 Hz)."""
    with manual_studio(1) as (_bus, backend):
        camera = started(backend, "cam_1")  # a manual bus that never pulses: the fetch waits
        slices = [0]
        pop = camera._device_pop

        def counted_pop(timeout_s: float):
            slices[0] += 1
            time.sleep(min(timeout_s, 0.005))  # a short slice: many chances to re-take the lock
            return pop(0.0)

        granted: list[int] = []
        device_health = camera._device_health

        def noted_health():
            granted.append(slices[0])
            return device_health()

        monkeypatch.setattr(camera, "_device_pop", counted_pop)
        monkeypatch.setattr(camera, "_device_health", noted_health)
        def fetch_until_stopped() -> None:
            with contextlib.suppress(CameraError):  # stop() ends the fetch: "cannot fetch"
                camera.try_fetch(3.0)

        fetching = threading.Thread(target=fetch_until_stopped)
        fetching.start()
        try:
            while slices[0] < 3:
                time.sleep(0.001)
            waited = []
            for _ in range(40):
                asked = slices[0]
                camera.health()
                waited.append(granted[-1] - asked)
                time.sleep(0.002)
        finally:
            camera.stop()
            fetching.join(5.0)
            camera.close()
        assert max(waited) <= 1, waited  # granted before the fetch's next slice but one
