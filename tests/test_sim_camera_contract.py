"""The sim backend passes the same camera contract as the GenICam backends.

Real time here (the contract checks host receive times against time.monotonic_ns): a
real-time trigger bus at 30 Hz drives Line0 while ``produce_frames`` is entered.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import threading
from collections.abc import Callable, Iterator

import pytest
from camera_contract import CameraContract

from acquisition.cameras.frame_ids import frames_lost_between
from acquisition.cameras.protocol import CameraSettings, TriggerMode
from acquisition.cameras.sim import SimBackend
from acquisition.cameras.sim_device import SimCameraSpec, SimDeviceModel
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

pytestmark = pytest.mark.system  # a real-time pulse thread

MODEL = SimDeviceModel(sensor_width=160, sensor_height=120)
SETTINGS = CameraSettings(width=160, height=120, exposure_us=2000.0, n_buffers=32)


@pytest.fixture(autouse=True)
def no_pulse_thread_left() -> Iterator[None]:
    yield  # set up first, torn down last: after the bus fixture closed its bus
    assert [t for t in threading.enumerate() if t.name == "sim-trigger-bus"] == []


@pytest.fixture
def bus() -> Iterator[SimulatedTriggerBus]:
    bus = SimulatedTriggerBus()
    bus.configure(TriggerConfig(rate_hz=30.0))
    yield bus
    bus.close()


class TestSimContract(CameraContract):
    @pytest.fixture
    def backend(self, bus: SimulatedTriggerBus) -> SimBackend:
        return SimBackend(3, bus=bus, model=MODEL)

    @pytest.fixture
    def camera_serial(self) -> str:
        return "SIM-0002"

    @pytest.fixture
    def settings(self) -> CameraSettings:
        return SETTINGS

    @pytest.fixture
    def quiet_settings(self) -> CameraSettings:
        return SETTINGS  # triggered: no pulse, no frame

    @pytest.fixture
    def produce_frames(
        self, bus: SimulatedTriggerBus
    ) -> Callable[[], contextlib.AbstractContextManager[None]]:
        @contextlib.contextmanager
        def pulsing() -> Iterator[None]:
            bus.arm()
            bus.start()
            try:
                yield
            finally:
                bus.stop()

        return pulsing

    @pytest.fixture
    def disconnect(self, backend: SimBackend, camera_serial: str) -> Callable[[], None]:
        return lambda: backend.unplug(camera_serial)

    @pytest.fixture
    def reconnect(self, backend: SimBackend, camera_serial: str) -> Callable[[], None]:
        return lambda: backend.plug_in(camera_serial)

    @pytest.fixture
    def shared_user_id(self, bus: SimulatedTriggerBus) -> tuple[SimBackend, str, tuple[str, ...]]:
        twins = [
            SimCameraSpec("SIM-A", "twin", 0, model=MODEL),
            SimCameraSpec("SIM-B", "twin", 1, model=MODEL),
        ]
        return SimBackend(cameras=twins, bus=bus), "twin", ("SIM-A", "SIM-B")


def test_free_run_in_real_time_ticks_on_absolute_deadlines() -> None:
    backend = SimBackend(1, model=MODEL, clock_seed=None)
    camera = backend.open("cam_1")
    try:
        camera.configure(
            dataclasses.replace(SETTINGS, trigger_mode=TriggerMode.OFF, frame_rate_hz=50.0)
        )
        camera.start()
        records = []
        for _ in range(5):
            with camera.fetch(5.0) as frame:
                records.append((frame.frame_id, frame.device_timestamp_ns))
        camera.stop()
    finally:
        camera.close()
    ids = [i for i, _ in records]
    stamps = [t for _, t in records]
    assert [frames_lost_between(a, b) for a, b in itertools.pairwise(ids)] == [0] * 4
    assert {b - a for a, b in itertools.pairwise(stamps)} == {20_000_000}
