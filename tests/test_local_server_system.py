"""The daemon as a real process: a fake global server (ControlServer with CURVE) drives it;
the pulses come over the simulated TTL wire from another process."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acquisition.local_server.host_recorder import GAPS_FILE
from acquisition.manifest import (
    HostManifest,
    TriggerRecord,
    file_digest,
    read_manifest,
    verify_index_files,
)
from acquisition.storage import RecordKind, SessionReader
from global_server.protocol.codec import encode
from global_server.protocol.control import ControlServer, ControlTimeout, RemoteError
from global_server.protocol.curve import init_keys, load_server_keys
from global_server.protocol.messages import (
    Arm,
    Configure,
    HostStatus,
    Preflight,
    PreflightReport,
    Register,
    Registered,
    SessionReport,
    SessionReportRequest,
    Shutdown,
    Start,
    Status,
    Stop,
    SyncRecords,
    Telemetry,
    TriggerArm,
    TriggerStart,
    TriggerStatusReport,
    TriggerStatusRequest,
)
from tests.local_server_rigs import write_sim_rig

pytestmark = pytest.mark.system
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class FakeGlobalServer:
    def __init__(self, endpoint, keys):
        self.registrations: queue.Queue = queue.Queue()
        self.telemetry: list[Telemetry] = []
        self.records: list[SyncRecords] = []
        self.server = ControlServer(endpoint, {
            Register: self._register,
            Telemetry: lambda m, p: self.telemetry.append(m),
            SyncRecords: lambda m, p: self.records.append(m),
        }, keys=keys)
        self.peer = None

    def _register(self, message, peer):
        self.peer = peer
        self.registrations.put(message)
        return Registered("test-global", 0.5)

    def wait_register(self, timeout_s=30.0) -> Register:
        return self.registrations.get(timeout=timeout_s)

    def request(self, message, timeout_s=30.0):
        return self.server.request(self.peer, message, timeout_s)

    def close(self):
        self.server.close()


def oms(*args, **kw):
    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.Popen([sys.executable, "-m", "global_server.cli", *args], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=kw.pop("stderr", None if os.environ.get("OMS_TEST_DAEMON_LOG") else subprocess.DEVNULL), **kw)


def stop_process(p):
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture
def studio(tmp_path):
    keys = tmp_path / "keys"
    init_keys(keys)
    endpoint = f"ipc://{tmp_path}/control"
    wire = f"ipc://{tmp_path}/wire"
    rig = write_sim_rig(tmp_path, 2, control=endpoint, trigger_host="trig",
                        extra="[sync]\nreceive_latency_ms = 16.0\n")
    return tmp_path, keys, endpoint, wire, rig


def wait_until(predicate, timeout_s=30.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def newest_index(gs):
    cams = [c for t in gs.telemetry[-1:] for c in t.cameras]
    return min((c.last_trigger_index or -1) for c in cams) if cams else -1


def test_kill_9_and_restart_resumes_the_session_and_a_stopped_pulse_source_is_survived(studio):
    tmp_path, keys, endpoint, wire, rig = studio
    gs = FakeGlobalServer(endpoint, load_server_keys(keys))
    daemon = oms("local-server", "--rig", str(rig), "--host", "solo", "--keys", str(keys), "--ttl-wire", wire, "--ring-mb", "16")
    pulses = None
    try:
        reg = gs.wait_register()
        assert (reg.host, reg.cameras, reg.session) == ("solo", ("cam_1", "cam_2"), None)
        assert gs.request(Configure("s1", rig.read_text(), "")).state == "configured"
        report = gs.request(Preflight("s1", 60.0))
        assert isinstance(report, PreflightReport)
        assert {c.name for c in report.checks} >= {"receive_buffer", "mtu", "free_space", "write_bandwidth",
                                                     "camera", "clock_sync"}
        assert [c.passed for c in report.checks if c.name == "camera"] == [True, True]
        assert tuple(gs.request(Arm("s1")).cameras) == ("cam_1", "cam_2")
        assert gs.request(Start("s1")).state == "recording"
        pulses = oms("trigger", "start", "--device", "sim", "--rate", "30", "--wire", wire, "--subscribers", "1")
        wait_until(lambda: newest_index(gs) > 30, what="30 indices recorded")
        daemon.kill()  # kill -9
        daemon.wait()
        time.sleep(1.0)  # ~30 pulses while it is down
        daemon = oms("local-server", "--rig", str(rig), "--host", "solo", "--keys", str(keys), "--ttl-wire", wire, "--ring-mb", "16")
        reg = gs.wait_register()
        assert reg.session == "s1"
        count = len(gs.telemetry)
        wait_until(lambda: len(gs.telemetry) > count and gs.telemetry[-1].state == "recording"
                   and newest_index(gs) > 90, what="recording again after the restart")
        stop_process(pulses)  # the pulse source stops mid-session: the daemon stays up
        time.sleep(1.5)
        status = gs.request(Status())
        assert isinstance(status, HostStatus) and status.state == "recording"
        ack = gs.request(Stop("s1"))
        assert ack.state == "stopped"
        gs.request(Shutdown())
        daemon.wait(30)
        assert daemon.returncode == 0
    finally:
        for p in (daemon, pulses):
            if p is not None:
                stop_process(p)
        gs.close()
    folder = tmp_path / "volume" / "s1" / "solo"
    gaps = (folder / GAPS_FILE).read_text()
    assert '"reason": "down' in gaps
    with SessionReader(folder) as reader:
        for name in ("cam_1", "cam_2"):
            records = {r.trigger_index: r.kind for r in reader.camera(name).records(payload=False)}
            newest = max(records)
            missing = [i for i in range(newest + 1) if i not in records]
            assert len(missing) <= 8, missing  # only what was pending in the reorder window at the kill
            down = [i for i, k in records.items() if k is not RecordKind.FRAME]
            # one run: the second the daemon was down plus its restart (seconds on a loaded machine)
            assert len(down) >= 15 and down == list(range(down[0], down[0] + len(down))), down
            assert sum(k is RecordKind.FRAME for k in records.values()) > 60


def test_unauthenticated_and_malformed_messages_and_a_server_gone_and_back_leave_it_recording(studio):
    tmp_path, keys, endpoint, wire, rig = studio
    rogue_keys = tmp_path / "rogue"
    init_keys(rogue_keys)
    rogue = FakeGlobalServer(endpoint, load_server_keys(rogue_keys))  # the wrong server key
    daemon = oms("local-server", "--rig", str(rig), "--host", "solo", "--keys", str(keys), "--ttl-wire", wire, "--ring-mb", "16")
    pulses = None
    try:
        with pytest.raises(queue.Empty):
            rogue.wait_register(4.0)  # the CURVE handshake fails: no command could reach it
        rogue.close()
        gs = FakeGlobalServer(endpoint, load_server_keys(keys))
        gs.wait_register()
        gs.request(Configure("s2", "", ""))
        gs.request(Arm("s2"))
        gs.request(Start("s2"))
        pulses = oms("trigger", "start", "--device", "sim", "--rate", "30", "--wire", wire, "--subscribers", "1")
        wait_until(lambda: newest_index(gs) > 5, what="recording")

        valid = encode(Status(), id=99)

        @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
        @given(st.one_of(
            st.binary(max_size=256),
            st.binary(min_size=1, max_size=64).map(lambda b: valid[: len(valid) // 2] + b),
            st.just(b"\x81\xa4type\xa9configure"), st.just(b"\xc7\x01\x05x"),  # missing fields, ext type
            st.just(b"\x92" * 10000),
        ))
        def throw(data):
            gs.server._queue(gs.peer.identity, data)

        throw()
        gs.server._queue(gs.peer.identity, b"\x00" * (5 << 20))  # oversize
        before = newest_index(gs)
        status = gs.request(Status(), 10.0)
        assert isinstance(status, HostStatus) and status.state == "recording"
        wait_until(lambda: newest_index(gs) > before + 15, what="still recording after the fuzz")
        assert daemon.poll() is None
        # the global server goes away and comes back: the daemon records on and registers again
        seen = newest_index(gs)
        gs.close()
        time.sleep(2.0)
        gs = FakeGlobalServer(endpoint, load_server_keys(keys))
        reg = gs.wait_register()
        assert reg.session == "s2"
        wait_until(lambda: newest_index(gs) > seen + 60, what="frames recorded while the server was gone")
        gs.request(Stop("s2"))
        gs.request(Shutdown())
        daemon.wait(30)
        gs.close()
    except ControlTimeout:
        raise
    finally:
        for p in (daemon, pulses):
            if p is not None:
                stop_process(p)


@pytest.fixture
def small_volume(tmp_path):
    """A 40 MB tmpfs as the recording volume (root)."""
    if os.geteuid() != 0 and not os.environ.get("OMS_REQUIRE_TRANSPORTS"):
        pytest.skip("mounting a tmpfs needs root")
    mount = tmp_path / "small"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=True)


def test_a_full_ring_in_record_mode_stops_that_recording_and_the_daemon_reports_it(tmp_path, small_volume):
    keys = tmp_path / "keys"
    init_keys(keys)
    endpoint, wire = f"ipc://{tmp_path}/control", f"ipc://{tmp_path}/wire"
    rig = write_sim_rig(tmp_path, 2, control=endpoint, trigger_host="trig", width=640, height=480,
                        extra="[sync]\nreceive_latency_ms = 16.0\n")
    rig.write_text(rig.read_text().replace(f'volume = "{tmp_path / "volume"}"', f'volume = "{small_volume}"'))
    gs = FakeGlobalServer(endpoint, load_server_keys(keys))
    args = ("local-server", "--rig", str(rig), "--host", "solo", "--keys", str(keys), "--ttl-wire", wire)
    daemon = oms(*args, "--ring-mb", "64", "--index-entries", "4096")  # 2 x 64 MB rings do not fit 40 MB
    pulses = None
    try:
        gs.wait_register()
        with pytest.raises(RemoteError, match=r"^failed: configure: .*volume .* is full: \d+ bytes wanted"):
            gs.request(Configure("big", "", ""))
        gs.request(Shutdown())
        daemon.wait(30)
        daemon = oms(*args, "--ring-mb", "8", "--index-entries", "4096")  # fits; record mode fills each after ~26 frames
        gs.wait_register()
        gs.request(Configure("s3", "", ""))
        gs.request(Arm("s3"))
        gs.request(Start("s3"))
        pulses = oms("trigger", "start", "--device", "sim", "--rate", "30", "--wire", wire, "--subscribers", "1")

        def full():
            cams = gs.telemetry[-1].cameras if gs.telemetry else []
            return len(cams) == 2 and all(c.health.startswith("stopped_full") for c in cams)

        wait_until(full, what="both rings full")
        assert any("recording stopped" in a and "oms archive" in a for a in gs.telemetry[-1].alarms)
        assert gs.request(Status()).state == "recording"  # up, answering, the session still open
        gs.request(Stop("s3"))
        gs.request(Shutdown())
        daemon.wait(30)
    finally:
        for p in (daemon, pulses):
            if p is not None:
                stop_process(p)
        gs.close()
    with SessionReader(small_volume / "s3" / "solo") as reader:
        for name in ("cam_1", "cam_2"):
            frames = [r for r in reader.camera(name).records() if r.kind is RecordKind.FRAME]
            assert 20 <= len(frames) <= 30
            assert all(r.image().shape == (480, 640) for r in frames)  # every committed frame intact


def test_the_trigger_host_drives_the_generator_and_refuses_bad_commands(tmp_path):
    keys = tmp_path / "keys"
    init_keys(keys)
    endpoint, wire = f"ipc://{tmp_path}/control", f"ipc://{tmp_path}/wire"
    rig = write_sim_rig(tmp_path, 2, control=endpoint, extra="[sync]\nreceive_latency_ms = 16.0\n")  # solo owns it
    gs = FakeGlobalServer(endpoint, load_server_keys(keys))
    daemon = oms("local-server", "--rig", str(rig), "--host", "solo", "--keys", str(keys), "--ttl-wire", wire,
                 "--ring-mb", "16", "--index-entries", "4096")
    try:
        gs.wait_register()
        with pytest.raises(RemoteError, match=r"^illegal_state: local server solo is idle; this needs configured$"):
            gs.request(Arm("s4"))
        with pytest.raises(RemoteError, match=r"^failed: session name 'a/b': 1-64 letters"):
            gs.request(Configure("a/b", "", ""))
        rig_text = rig.read_text()
        other = rig_text.replace('serial = "SIM-0002"', 'serial = "SIM-0009"')
        with pytest.raises(RemoteError, match=r"^failed: configure: camera cam_2: serial 'SIM-0009' in the global "
                                              r"server's rig, 'SIM-0002' here; this local server was started with "
                                              r"--rig .*rig.toml: start it with the global server's rig file$"):
            gs.request(Configure("s4", other, ""))
        fewer = rig_text.replace('serial = "SIM-0002"\nhost = "solo"', 'serial = "SIM-0002"\nhost = "elsewhere"')
        fewer = fewer.replace('[[host]]', '[[host]]\nname = "elsewhere"\naddress = "127.0.0.2"\n\n[[host]]', 1)
        with pytest.raises(RemoteError, match=r"^failed: configure: the global server's rig gives host solo cameras "
                                              r"cam_1; this host's rig gives it cam_1, cam_2; "):
            gs.request(Configure("s4", fewer, ""))
        with pytest.raises(RemoteError, match=r"^failed: configure: the global server's rig does not load: "):
            gs.request(Configure("s4", "[trigger", ""))
        assert not (tmp_path / "volume" / "s4").exists()  # a refused configure leaves nothing
        gs.request(Configure("s4", rig_text, "# calibration\n", {"subject": "M7", "notes": "n"}))
        with pytest.raises(RemoteError, match=r"^illegal_state: local server solo has session 's4', not 'other'$"):
            gs.request(Arm("other"))
        gs.request(Arm("s4"))
        gs.request(Start("s4"))
        assert gs.request(TriggerArm(30.0)).state == "trigger_armed"
        assert gs.request(TriggerStart(45)).state == "trigger_running"
        wait_until(lambda: gs.request(TriggerStatusRequest()).pulses_emitted == 45, what="45 pulses")
        report = gs.request(TriggerStatusRequest())
        assert isinstance(report, TriggerStatusReport) and report.counts_pulses
        time.sleep(1.0)
        assert gs.request(Stop("s4", 44)).detail == "90 frames committed"
        report = gs.request(SessionReportRequest("s4"))
        assert isinstance(report, SessionReport)
        assert (report.frames_expected, report.frames_received, report.gaps) == (90, 90, 0)
        with pytest.raises(RemoteError, match=r"^failed: local server solo: no session 'nope'$"):
            gs.request(SessionReportRequest("nope"))
        gs.request(Shutdown())
        daemon.wait(30)
        assert daemon.returncode == 0
    finally:
        stop_process(daemon)
        gs.close()
    with SessionReader(tmp_path / "volume" / "s4" / "solo") as reader:
        for name in ("cam_1", "cam_2"):
            assert [r.kind for r in reader.camera(name).records(payload=False)] == [RecordKind.FRAME] * 45
    folder = tmp_path / "volume" / "s4" / "solo"
    manifest = read_manifest(folder)  # the one the daemon sent, on its volume
    assert HostManifest.from_dict(report.manifest) == manifest
    assert (manifest.session, manifest.host, manifest.state) == ("s4", "solo", "finalized")
    assert manifest.metadata.subject == "M7" and manifest.metadata.notes == "n"
    assert manifest.rig == file_digest(folder / "rig.toml", folder) and (folder / "rig.toml").read_text() == rig_text
    assert manifest.calibration == file_digest(folder / "calibration.toml", folder)
    assert manifest.trigger == TriggerRecord("sim", 30.0, 45, True)
    assert manifest.started_utc and manifest.stopped_utc and manifest.started_utc < manifest.stopped_utc
    assert [(c.name, c.serial, c.frames_expected, c.frames_received, c.gaps) for c in manifest.cameras] == [
        ("cam_1", "SIM-0001", 45, 45, ()), ("cam_2", "SIM-0002", 45, 45, ())]
    assert manifest.cameras[0].settings["exposure_us"] == 2000.0
    assert verify_index_files(manifest, folder) == []


def test_a_host_the_rig_does_not_declare_is_an_operator_error(tmp_path):
    rig = write_sim_rig(tmp_path, 1)
    done = subprocess.run([sys.executable, "-m", "global_server.cli", "local-server", "--rig", str(rig),
                           "--host", "nope"], env={**os.environ, "PYTHONPATH": ROOT}, cwd=ROOT,
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.strip().endswith(f"{rig}: no [[host]] named 'nope' (hosts: 'solo')")
