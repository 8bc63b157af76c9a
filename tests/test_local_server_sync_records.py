"""The daemon's sync records keep their 0.1 s cadence whatever building telemetry costs.

Telemetry reads every camera's health, and a health read waits for the camera's lock,
which a grab thread waiting for its next frame holds (about 0.1 s a camera at 5 Hz). When
the records were sent from the same loop, under the same lock, they left the host in
bursts once a second, up to a second late: in ``oms demo`` the trigger host's first records
reached the global server more than ``stall_timeout_s`` after its first frame, and sync
health raised false ``stalled`` alarms on all of its cameras."""

from __future__ import annotations

import threading

from acquisition.cameras.sim import SimBackend
from acquisition.cameras.sim_device import SimDeviceModel
from acquisition.local_server.daemon import LocalServer
from global_server.protocol.control import ControlServer
from global_server.protocol.messages import (
    Register,
    Registered,
    Stop,
    SyncRecords,
    Telemetry,
)
from tests.local_server_rigs import record_with_pulses, write_sim_rig
from trigger.sim_bus import SimulatedTriggerBus


class RecordingGlobalServer:
    """Accepts the host's registration and keeps the trigger indices its sync records name."""

    def __init__(self, endpoint: str) -> None:
        self.registered = threading.Event()
        self.changed = threading.Condition()
        self.indices: list[int] = []
        self.server = ControlServer(
            endpoint,
            {
                Register: self._register,
                SyncRecords: self._records,
                Telemetry: lambda m, p: None,
            },
        )

    def _register(self, message: Register, peer: object) -> Registered:
        self.registered.set()
        return Registered("test-global", 0.5)

    def _records(self, message: SyncRecords, peer: object) -> None:
        with self.changed:
            self.indices += [r.trigger_index for r in message.records]
            self.changed.notify_all()

    def newest(self) -> int:
        with self.changed:
            return max(self.indices, default=-1)

    def wait_past(self, index: int, timeout_s: float) -> bool:
        with self.changed:
            return self.changed.wait_for(lambda: max(self.indices, default=-1) > index, timeout_s)

    def close(self) -> None:
        self.server.close()


def test_sync_records_are_sent_while_a_telemetry_build_is_held_up(tmp_path) -> None:
    endpoint = f"ipc://{tmp_path}/control"
    rig = write_sim_rig(tmp_path, 1, control=endpoint, rate_hz=50.0)
    gs = RecordingGlobalServer(endpoint)
    bus = SimulatedTriggerBus()
    backend = SimBackend(1, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    server = LocalServer(
        rig,
        "solo",
        backend=backend,
        ttl_wire=f"ipc://{tmp_path}/wire",
        ring_overrides={"ring_bytes": 8 << 20, "index_entries": 4096, "direct_io": False},
        telemetry_interval_s=0.2,
    )
    building, release = threading.Event(), threading.Event()
    real_telemetry = server._telemetry_builder.telemetry

    def held_up_telemetry(recorder, session, state, interval_s):
        if state == "recording":  # a telemetry build that takes as long as the test wants
            building.set()
            release.wait(30.0)
        return real_telemetry(recorder, session, state, interval_s)

    server._telemetry_builder.telemetry = held_up_telemetry
    try:
        assert gs.registered.wait(20.0), "the local server did not register"
        record_with_pulses(server, bus)
        assert building.wait(20.0), "no telemetry was built while recording"
        sent_before = gs.newest()
        # pulses keep coming: their frames' records must reach the server while telemetry is held up
        assert gs.wait_past(sent_before + 10, 20.0), (
            f"no sync record past trigger index {sent_before} while telemetry was being built"
        )
        assert not release.is_set() and building.is_set()
        release.set()
        bus.stop()
        server._stop(Stop("s1", None), None)
    finally:
        release.set()
        server.close()
        gs.close()
        bus.close()
        backend.close()
