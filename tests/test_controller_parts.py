"""The session controller's parts, without sockets or processes: the register and start
checks, a host's status line, the sync records' intake into the session record, and the
session folder's report (the system tests in test_controller.py run them all together)."""

from __future__ import annotations

import pathlib
import re

import pytest

from acquisition.rig_model import RigFile
from global_server import host_links, session_checks, session_folder, session_record
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed
from global_server.session_record import SessionRecord
from global_server.session_state import SessionCommand, SessionState, SessionStateMachine
from global_server.sim_studio import load_sim_rig


@pytest.fixture
def rig(tmp_path: pathlib.Path) -> RigFile:
    return load_sim_rig(tmp_path, 4, 2)  # cam_1, cam_3 on local1; cam_2, cam_4 on local2; 30 Hz


def _telemetry(**kwargs: object) -> m.Telemetry:
    fields: dict[str, object] = dict(
        host="local1", sent_ns=0, session=None, state="idle", cameras=(), disk_write_mb_s=0.0,
        disk_fill=0.5, cpu_percent=0.0, memory_percent=0.0, clock_sync="synchronised (ptp)",
    )  # fmt: skip
    fields.update(kwargs)
    return m.Telemetry(**fields)


def _record(camera: str, index: int, host_ms: float) -> m.SyncRecord:
    ns = int(host_ms * 1e6)
    return m.SyncRecord(camera, index, index, ns, None, ns)


def test_register_check_names_the_version_the_host_and_the_cameras(rig: RigFile) -> None:
    with pytest.raises(
        CommandFailed,
        match=r"^local server 'local1' runs openmonkeystudio 0\.1, this global server runs 0\.2: "
        r"install one version on every host$",
    ) as exc:
        host_links.check_register(rig, "0.2", m.Register("local1", "0.1", ("cam_1", "cam_3"), 7))
    assert exc.value.code is m.ErrorCode.VERSION_MISMATCH
    with pytest.raises(
        CommandFailed,
        match=rf"^host 'local9' is not in the rig {re.escape(str(rig.path))} \(hosts: local1, local2\)$",
    ):
        host_links.check_register(rig, "0.2", m.Register("local9", "0.2", ("cam_1",), 7))
    with pytest.raises(
        CommandFailed, match=r"^host 'local1' has cameras cam_1; the rig gives it cam_1, cam_3$"
    ):
        host_links.check_register(rig, "0.2", m.Register("local1", "0.2", ("cam_1",), 7))
    host_links.check_register(rig, "0.2", m.Register("local1", "0.2", ("cam_3", "cam_1"), 7))


def test_a_hosts_status_line_gathers_its_alarms(rig: RigFile) -> None:
    assert host_links.host_status("local1", None, None) == m.HostStatus(
        "local1", "not connected", None, (), ()
    )
    link = host_links.HostLink("local1", b"id", ("cam_1",), "0.2", 7, session="s1")
    assert host_links.host_status("local1", link, None) == m.HostStatus(
        "local1", "registered", "s1", (), ()
    )
    link.telemetry = _telemetry(
        state="recording",
        session="s1",
        disk_fill=0.95,
        clock_sync="unsynchronised",
        alarms=("hot",),
    )
    link.alive = False
    assert host_links.host_status("local1", link, None) == m.HostStatus(
        "local1", "lost", "s1", (), ("lost: no heartbeat", "hot", "disk 95% full", "clock unsynchronised")
    )  # fmt: skip
    link.alive = True
    fresh = m.HostStatus("local1", "draining", "s1", (), ("hot", "fan"))
    assert host_links.host_status("local1", link, fresh).alarms == (
        "hot", "disk 95% full", "clock unsynchronised", "fan",
    )  # fmt: skip
    assert host_links.missing_hosts(rig, {"local1": link}) == ["local2"]
    link.alive = False
    assert host_links.missing_hosts(rig, {"local1": link}) == ["local1", "local2"]


@pytest.mark.parametrize(
    ("request_", "message"),
    [
        (m.SessionStart("-x"), r"^session name '-x': expected 1-64 letters, digits, '\.', '_' or '-', starting with a letter or digit$"),
        (m.SessionStart("a", duration_s=1.0, pulses=3), r"^give a session a duration or a pulse count, not both$"),
        (m.SessionStart("a", pulses=0), r"^session pulses must be > 0, got 0$"),
        (m.SessionStart("a", duration_s=float("nan")), r"^session duration_s must be > 0, got nan$"),
    ],
)  # fmt: skip
def test_a_start_request_is_checked(request_: m.SessionStart, message: str) -> None:
    with pytest.raises(CommandFailed, match=message):
        session_checks.check_start_request(request_)


def test_the_hosts_replies_along_a_start_are_checked(rig: RigFile, tmp_path: pathlib.Path) -> None:
    failed = CommandFailed(m.ErrorCode.FAILED, "host local2 is not connected")
    with pytest.raises(
        CommandFailed, match=r"^arm failed on 1 host\(s\): local2: host local2 is not connected$"
    ):
        session_checks.expect_replies({"local1": m.Armed("local1", ()), "local2": failed}, "arm")
    bad = m.PreflightCheck("mtu", False, "1500", "set 9000", camera="cam_1")
    with pytest.raises(
        CommandFailed, match=r"^pre-flight failed: local1 cam_1 mtu: 1500 \(set 9000\)$"
    ):
        session_checks.check_preflight({"local1": m.PreflightReport("local1", False, (bad,))})
    with pytest.raises(CommandFailed, match=r"^host local1 did not arm cam_3$"):
        session_checks.check_armed(rig, {"local1": m.Armed("local1", ("cam_1",))})
    running = SessionRecord(SessionStateMachine("s1"), m.SessionStart("s1"), 30.0)
    running.machine.apply(SessionCommand.CONFIGURE, at_ns=1)
    with pytest.raises(
        CommandFailed, match=r"^session s1 is configured: stop it before starting another$"
    ):
        session_checks.check_can_start(running, m.SessionStart("s2"), tmp_path, [], rig)
    with pytest.raises(
        CommandFailed,
        match=r"^cannot start s2: host\(s\) local2 not connected \(1 of 2 registered\)$",
    ):
        session_checks.check_can_start(None, m.SessionStart("s2"), tmp_path, ["local2"], rig)


def test_sync_records_build_the_sessions_health_intervals_and_report(
    rig: RigFile, tmp_path: pathlib.Path
) -> None:
    session = SessionRecord(SessionStateMachine("s1"), m.SessionStart("s1", pulses=90), 30.0)
    period_ms = 1000 / 30
    records = [_record("cam_1", i, 100 + i * period_ms) for i in (0, 1, 2, 40)]
    records.append(_record("cam_9", 0, 100))  # not of the rig: ignored
    gaps = (m.GapRecord("cam_1", "missed_pulse", 3, 39),)
    batch = m.SyncRecords("local1", "s1", tuple(records), gaps)
    session_record.feed_sync_records(session, rig, batch)
    assert session.health is not None and session.timeline is not None
    assert session.last_frame["cam_1"] == (40, int((100 + 40 * period_ms) * 1e6))
    assert "cam_9" not in session.last_frame
    # one bin a second (30 pulses): 1 s-bin 0 saw period intervals, bin 1 the mean over the gap
    assert session.intervals["cam_1"][0] == pytest.approx(period_ms, abs=1e-3)
    assert session.intervals["cam_1"][1] == pytest.approx(period_ms, abs=1e-3)
    assert session_record.down_from(session, session.timeline, ("cam_1", "cam_3")) == 41
    session_record.note_down(session, "local1", ("cam_1", "cam_3"), 41, 45)
    session_record.note_down(session, "local1", ("cam_1",), 45, 45)  # back at once: no gap
    assert session.down_gaps == [
        m.GapRecord("cam_1", "down", 41, 44, "host local1 was down"),
        m.GapRecord("cam_3", "down", 41, 44, "host local1 was down"),
    ]
    assert not session_record.drained(session, {"cam_1", "cam_2"}, 40)  # cam_2 sent nothing
    assert session_record.drained(session, {"cam_1"}, 40)

    (tmp_path / "s1").mkdir()  # as the start makes it
    report = session_folder.write_report(
        tmp_path, session, [], 45, ["local2: no manifest"], SessionState.FINALIZED
    )
    session_folder.write_state(tmp_path, session)
    assert (report["gaps"], report["gap_indices"], report["pulses_emitted"]) == (2, 8, 45)
    assert report["problems"] == ["local2: no manifest"]
    assert report["intervals"]["bin_s"] == 1.0
    assert report["sync"]["cameras"]["cam_1"]["frames"] == 4
    assert session_folder.sessions(tmp_path) == ("s1",)
    assert session_folder.read_report(tmp_path, "s1") == report
    message = session_folder.report_message(tmp_path, "s1")
    assert (message.name, message.state, message.gaps, message.manifest) == (
        "s1", "finalized", 2, report,
    )  # fmt: skip
    with pytest.raises(
        CommandFailed, match=r"^no report of session '\.\./s1' \(sessions with one: s1\)$"
    ):
        session_folder.read_report(tmp_path, "../s1")
