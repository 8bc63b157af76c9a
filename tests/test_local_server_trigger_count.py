"""The trigger host's daemon feeds a counting box's count to its pulse timeline (in-process:
a sim studio whose cameras do not hear the pulses, so the timeline starts at the first
frame, as on a real coax-triggered host)."""

from __future__ import annotations

import dataclasses
import threading
import time

from acquisition.cameras.sim import SimBackend
from acquisition.cameras.sim_device import SimDeviceModel
from acquisition.local_server.daemon import LocalServer
from global_server.protocol.messages import Stop, TriggerStatusRequest
from tests.local_server_rigs import record_with_pulses, write_sim_rig
from trigger.protocol import TriggerStatus
from trigger.sim_bus import SimulatedTriggerBus


class BoxThatCountedMore:
    """A counting box that emitted ``extra`` pulses before the cameras saw any."""

    def __init__(self, bus: SimulatedTriggerBus, extra: int) -> None:
        self.bus, self.extra = bus, extra

    def status(self) -> TriggerStatus:
        s = self.bus.status()
        return dataclasses.replace(s, pulses_emitted=(s.pulses_emitted or 0) + self.extra)

    def close(self) -> None:
        pass


def test_a_count_that_disagrees_with_the_host_timeline_moves_it_and_raises_the_alarm(tmp_path) -> None:
    rig = write_sim_rig(tmp_path, 1, control=f"ipc://{tmp_path}/control", rate_hz=50.0)
    bus = SimulatedTriggerBus()
    backend = SimBackend(1, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    server = LocalServer(rig, "solo", backend=backend, ttl_wire=f"ipc://{tmp_path}/wire",
                         ring_overrides={"ring_bytes": 8 << 20, "index_entries": 4096, "direct_io": False})
    try:
        server.generator.close()
        server.generator = BoxThatCountedMore(bus, 3)
        record_with_pulses(server, bus)
        recorder = server.recorder
        deadline = time.monotonic() + 20
        while recorder.timeline.timeline is None or recorder.status()[0].frames < 5:
            assert time.monotonic() < deadline, "no frames"
            time.sleep(0.05)
        assert not recorder.timeline.hears_pulses
        report = server._trigger_status(TriggerStatusRequest(), None)
        assert report.counts_pulses
        alarms = [a for a in recorder.recent_alarms() if "the trigger box counted" in a]
        assert len(alarms) == 1 and "the timeline was moved by -" in alarms[0], recorder.recent_alarms()
        now = time.monotonic_ns()
        assert abs(recorder.timeline.timeline.emitted_by(now) - (bus.status().pulses_emitted + 3)) <= 1
        bus.stop()
        server._stop(Stop("s1", None), None)
    finally:
        server.close()
        bus.close()
        backend.close()


class SlowGenerator:
    """A generator whose status query takes as long as a 33120A's over RS-232."""

    def __init__(self, bus: SimulatedTriggerBus, counts: bool) -> None:
        self.bus, self.counts, self.asked_from = bus, counts, []

    def status(self) -> TriggerStatus:
        self.asked_from.append(threading.current_thread().name)
        time.sleep(0.6)
        return dataclasses.replace(self.bus.status(), counts_pulses=self.counts)

    def close(self) -> None:
        pass


def test_the_count_is_polled_off_the_telemetry_loop_and_a_device_that_cannot_count_once(tmp_path) -> None:
    # a slow status query on the telemetry loop held back the sync records: stall alarms
    rig = write_sim_rig(tmp_path, 1, control=f"ipc://{tmp_path}/control", rate_hz=50.0)
    bus = SimulatedTriggerBus()
    backend = SimBackend(1, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    server = LocalServer(rig, "solo", backend=backend, ttl_wire=f"ipc://{tmp_path}/wire",
                         ring_overrides={"ring_bytes": 8 << 20, "index_entries": 4096, "direct_io": False},
                         telemetry_interval_s=0.2)
    try:
        server.generator.close()
        server.generator = slow = SlowGenerator(bus, counts=False)
        record_with_pulses(server, bus)
        time.sleep(2.5)  # several telemetry intervals
        assert slow.asked_from == ["trigger-count"]  # its own thread, and once: it cannot count
        bus.stop()
        server._stop(Stop("s1", None), None)
    finally:
        server.close()
        bus.close()
        backend.close()
