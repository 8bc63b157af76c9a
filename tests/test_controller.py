"""The session controller against simulated local servers that are real ZeroMQ peers
speaking the protocol (acquisition.local_server.sim_local_server), in this process."""

from __future__ import annotations

import json
import pathlib
import threading
import time
from collections.abc import Iterator

import pytest

from acquisition.local_server.sim_local_server import Fault, FaultKind, SimLocalServer
from acquisition.manifest import MANIFEST_FILE
from acquisition.rig_model import RigFile
from global_server.controller import SessionController
from global_server.protocol import messages as m
from global_server.protocol.codec import MAX_MESSAGE_BYTES
from global_server.protocol.control import CommandFailed, ControlClient, ControlTimeout, RemoteError
from global_server.protocol.curve import init_keys, load_client_keys, load_server_keys
from global_server.session_state import SessionState
from global_server.sim_studio import WIRE_FILE, load_sim_rig

pytestmark = pytest.mark.system
FINAL = [SessionState.FINALIZED, SessionState.FAILED]


class Studio:
    """A rig of 4 cameras on 2 hosts, its controller and one sim local server per host."""

    def __init__(
        self, folder: pathlib.Path, *, faults=(), keys: pathlib.Path | None = None
    ) -> None:
        self.folder = folder
        self.rig: RigFile = load_sim_rig(folder, 4, 2, skew_alarm_ms=3.0)
        self.keys = keys
        self.alerts: list[str] = []
        self.changed = threading.Condition()
        self.controller = self.new_controller()
        self.hosts: dict[str, SimLocalServer] = {}
        for host in ("local1", "local2"):
            self.hosts[host] = self.host(host, faults)

    def new_controller(self) -> SessionController:
        keys = None if self.keys is None else load_server_keys(self.keys)
        controller = SessionController(
            self.rig, self.folder / "global", keys=keys, drain_timeout_s=3.0
        )
        controller.subscribe_alerts(self._alert)
        return controller

    def _alert(self, text: str) -> None:
        with self.changed:
            self.alerts.append(text)
            self.changed.notify_all()

    def wait_alert(self, prefix: str, timeout_s: float = 10.0) -> str:
        with self.changed:
            self.changed.wait_for(lambda: any(a.startswith(prefix) for a in self.alerts), timeout_s)
            found = [a for a in self.alerts if a.startswith(prefix)]
        assert found, f"no alert starting {prefix!r} in {self.alerts}"
        return found[0]

    def host(self, name: str, faults=(), version: str | None = None) -> SimLocalServer:
        cams = [c.name for c in self.rig.cameras_on(name)]
        return SimLocalServer(
            self.rig.endpoints.control, name, cams, f"ipc://{self.folder / WIRE_FILE}", self.folder / "volume" / name,
            owns_trigger=name == "local1", faults=[f for f in faults if f.camera in cams], keys=self.keys,
            software_version=version or self.controller.version,
        )  # fmt: skip

    def close(self) -> None:
        for h in self.hosts.values():
            h.close()
        self.controller.close()


@pytest.fixture
def studio(tmp_path: pathlib.Path) -> Iterator[Studio]:
    s = Studio(tmp_path)
    assert s.controller.wait_for_hosts(10)
    yield s
    s.close()


def test_a_session_starts_by_handshakes_stops_and_writes_merged_and_host_manifests(
    studio: Studio,
) -> None:
    c = studio.controller
    reply = c.start(m.SessionStart("s1", pulses=30, subject="M1", experimenter="ab"))
    assert (reply.name, reply.state) == ("s1", "recording")
    assert c.wait_for_state(FINAL, 20)
    assert c.session_state is SessionState.FINALIZED
    report = c.report("s1")
    assert (
        report["state"],
        report["frames_expected"],
        report["frames_received"],
        report["gaps"],
    ) == ("finalized", 120, 120, 0)
    assert report["pulses_emitted"] == 30
    assert set(report["cameras"]) == {"cam_1", "cam_2", "cam_3", "cam_4"}
    assert report["metadata"]["subject"] == "M1"
    for host, folder in report["folders"].items():
        manifest = json.loads((pathlib.Path(folder) / MANIFEST_FILE).read_text())
        assert manifest["host"] == host and manifest["session"] == "s1"
        assert (c.state_dir / "s1" / "hosts" / host / MANIFEST_FILE).is_file()
    assert c.sessions() == ("s1",)
    assert report["sync"]["alarms"]["missing_frame"] == 0


def test_gaps_from_the_hosts_reach_the_merged_report(tmp_path: pathlib.Path) -> None:
    s = Studio(tmp_path, faults=[Fault.parse("drop:cam_2:7"), Fault.parse("miss:cam_3:11")])
    try:
        assert s.controller.wait_for_hosts(10)
        s.controller.start(m.SessionStart("gappy", pulses=20))
        assert s.controller.wait_for_state(FINAL, 20)
        r = s.controller.report("gappy")
        assert r["cameras"]["cam_2"]["gaps_by_kind"]["transport_loss"] == 1
        assert r["cameras"]["cam_3"]["gaps_by_kind"]["missed_pulse"] == 1
        assert (r["frames_received"], r["gaps"]) == (78, 2)
        s.wait_alert(
            "sync: camera 'cam_2' has no frame for trigger index 7 (a gap record explains it)"
        )
    finally:
        s.close()


def test_a_burst_that_ends_raises_no_stall_while_a_camera_that_stops_mid_burst_does(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a trigger link slower than stall_timeout_s (2 s) to stop: the burst is long over by
    # the time the stop has the pulse count; cam_2 delivers nothing for indices 20-99 (2.7 s)
    real_stop = SimLocalServer._trigger_stop

    def slow_stop(self: SimLocalServer, msg: m.TriggerStop, peer: object) -> m.Message:
        time.sleep(3.0)
        return real_stop(self, msg, peer)

    monkeypatch.setattr(SimLocalServer, "_trigger_stop", slow_stop)
    s = Studio(tmp_path, faults=[Fault(FaultKind.DROP, "cam_2", k) for k in range(20, 100)])
    try:
        assert s.controller.wait_for_hosts(10)
        s.controller.start(m.SessionStart("burst", pulses=120))
        assert s.controller.wait_for_state(FINAL, 30)
        r = s.controller.report("burst")
        assert r["pulses_emitted"] == 120
        stalls = [a for a in s.alerts if "delivered nothing" in a]
        assert len(stalls) == 1 and stalls[0].startswith("sync: camera 'cam_2' "), s.alerts
        assert r["sync"]["alarms"]["stalled"] == 1
    finally:
        s.close()


def test_a_camera_of_the_trigger_host_that_never_delivers_is_stalled(
    tmp_path: pathlib.Path,
) -> None:
    # cam_1 is on local1, the host that owns the trigger: not one of its frames arrives
    s = Studio(tmp_path, faults=[Fault(FaultKind.DROP, "cam_1", k) for k in range(120)])
    try:
        assert s.rig.trigger.host == "local1" and s.rig.camera("cam_1").host == "local1"
        assert s.controller.wait_for_hosts(10)
        s.controller.start(m.SessionStart("silent", pulses=120))
        assert s.controller.wait_for_state(FINAL, 30)
        stalls = [a for a in s.alerts if "delivered nothing" in a]
        assert len(stalls) == 1 and stalls[0].startswith("sync: camera 'cam_1' "), s.alerts
        assert s.controller.report("silent")["sync"]["alarms"]["stalled"] == 1
    finally:
        s.close()


def test_the_report_carries_the_sessions_exposure_spread(studio: Studio) -> None:
    c = studio.controller
    c.start(m.SessionStart("spread", pulses=30))
    assert c.wait_for_state(FINAL, 20)
    sync = c.report("spread")["sync"]
    # the sim's cameras expose on the pulse edge: every index timed, spread 0
    assert sync["spread_indices"] == 30
    assert (sync["spread_p50_ms"], sync["spread_p99_ms"], sync["spread_max_ms"]) == (0.0, 0.0, 0.0)


def test_a_failed_preflight_aborts_the_start_naming_host_camera_and_check(
    tmp_path: pathlib.Path,
) -> None:
    s = Studio(tmp_path, faults=[Fault.parse("preflight:cam_4:0")])
    try:
        assert s.controller.wait_for_hosts(10)
        with pytest.raises(
            CommandFailed,
            match=r"^pre-flight failed: local2 cam_4 camera: does not answer \(simulated fault\) \(check cam_4's cable and power\)$",
        ):
            s.controller.start(m.SessionStart("nope", pulses=10))
        assert s.controller.session_state is SessionState.FAILED
        assert s.hosts["local1"]._state == "configured"  # nothing was armed
    finally:
        s.close()


def test_illegal_commands_name_the_state(studio: Studio) -> None:
    c = studio.controller
    with pytest.raises(CommandFailed, match=r"^no session is recording \(the last one is idle\)$"):
        c.stop()
    c.start(m.SessionStart("busy", duration_s=30))
    with pytest.raises(
        CommandFailed, match=r"^session busy is recording: stop it before starting another$"
    ):
        c.start(m.SessionStart("other", pulses=5))
    c.stop()
    with pytest.raises(
        CommandFailed, match=r"^session 'busy' exists already; choose another name$"
    ):
        c.start(m.SessionStart("busy", pulses=5))
    with pytest.raises(CommandFailed, match=r"^session name 'a b': expected 1-64 letters"):
        c.start(m.SessionStart("a b", pulses=5))
    with pytest.raises(CommandFailed, match=r"^session pulses must be > 0, got 0$"):
        c.start(m.SessionStart("zero", pulses=0))


def test_a_start_without_every_host_names_the_missing_one(tmp_path: pathlib.Path) -> None:
    s = Studio(tmp_path)
    try:
        s.hosts.pop("local2").close()
        assert s.controller.wait_for_hosts(0.5) is False
        with pytest.raises(
            CommandFailed,
            match=r"^cannot start x: host\(s\) local2 not connected \(1 of 2 registered\)$",
        ):
            s.controller.start(m.SessionStart("x", pulses=5))
    finally:
        s.close()


def test_another_software_version_is_refused_naming_both(studio: Studio) -> None:
    client = ControlClient(studio.rig.endpoints.control)
    try:
        with pytest.raises(
            RemoteError,
            match=rf"^version_mismatch: local server 'local2' runs openmonkeystudio 9\.9\.9, this global server runs {studio.controller.version}",
        ):
            client.request(m.Register("local2", "9.9.9", ("cam_2", "cam_4"), 1), 5.0)
        with pytest.raises(RemoteError, match=r"^failed: host 'elsewhere' is not in the rig"):
            client.request(m.Register("elsewhere", studio.controller.version, ("cam_2",), 1), 5.0)
    finally:
        client.close()


def test_a_lost_host_is_alerted_the_others_keep_recording_and_it_rejoins_with_down_gaps(
    studio: Studio,
) -> None:
    c = studio.controller
    c.start(m.SessionStart("lost", duration_s=60))
    studio.hosts.pop("local2").close()
    assert "(cameras cam_2, cam_4); the other hosts keep recording" in studio.wait_alert(
        "host local2 lost at trigger index"
    )
    assert c.session_state is SessionState.RECORDING
    studio.hosts["local2"] = studio.host("local2")  # the restarted process: it has no session
    studio.wait_alert("host local2 rejoined session lost at trigger index")
    c.stop()
    r = c.report("lost")
    down = [g for g in r["down_gaps"] if g["camera"] == "cam_2"]
    assert (
        len(down) == 1
        and down[0]["kind"] == "down"
        and down[0]["last_index"] >= down[0]["first_index"]
    )
    assert r["cameras"]["cam_2"]["gaps"] >= 1
    assert r["cameras"]["cam_1"]["received"] > 0


def test_a_restarted_global_server_rebuilds_the_session_from_the_hosts(studio: Studio) -> None:
    studio.controller.start(m.SessionStart("survivor", duration_s=60))
    studio.controller.close()
    studio.controller = studio.new_controller()  # the same endpoint; the hosts re-register
    assert studio.controller.wait_for_hosts(10)
    assert studio.controller.wait_for_state([SessionState.RECORDING], 5)
    studio.wait_alert("session survivor rebuilt from the local servers")
    studio.controller.stop()
    r = studio.controller.report("survivor")
    assert r["rebuilt"] is True and r["state"] == "finalized" and r["frames_received"] > 0


def test_malformed_and_oversize_messages_are_answered_and_the_server_stays_up(
    studio: Studio,
) -> None:
    client = ControlClient(studio.rig.endpoints.control)
    try:
        client.send_raw(b"\xc1 not msgpack")
        client.send_raw(b"\x00" * (MAX_MESSAGE_BYTES + 1))
        reply = client.request(m.Status(), 5.0)
        assert isinstance(reply, m.RigStatus) and [h.host for h in reply.hosts] == [
            "local1",
            "local2",
        ]
        errors = studio.controller.server.stats().errors_sent
        assert errors.get("malformed", 0) >= 1 and errors.get("oversize", 0) >= 1
        # telemetry from a peer that never registered is ignored, not trusted
        client.send(m.SyncRecords("local1", "x", (m.SyncRecord("cam_1", 0, 1, 0, None, None),)))
        assert isinstance(client.request(m.Status(), 5.0), m.RigStatus)
    finally:
        client.close()


def test_an_unauthenticated_client_cannot_start_anything(tmp_path: pathlib.Path) -> None:
    keys = tmp_path / "keys"
    init_keys(keys)
    s = Studio(tmp_path / "rig", keys=keys)
    try:
        assert s.controller.wait_for_hosts(10)  # the hosts hold the allowed key
        plain = ControlClient(s.rig.endpoints.control)
        try:
            with pytest.raises(ControlTimeout):
                plain.request(m.SessionStart("intruder", pulses=5), 1.0)
        finally:
            plain.close()
        stranger_keys = tmp_path / "stranger"
        init_keys(stranger_keys)
        stranger = load_client_keys(stranger_keys)
        forged = ControlClient(
            s.rig.endpoints.control,
            keys=type(stranger)(
                stranger.public, stranger.secret, load_client_keys(keys).server_public
            ),
        )
        try:
            with pytest.raises(ControlTimeout):
                forged.request(m.SessionStart("intruder", pulses=5), 1.0)
        finally:
            forged.close()
        assert s.controller.session_state is None and s.controller.sessions() == ()
    finally:
        s.close()
