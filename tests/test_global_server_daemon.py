"""End to end: the session controller drives real local-server daemon processes
(``oms local-server``, sim cameras in pattern mode at a small frame size) on loopback."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from acquisition.manifest import file_digest, read_manifest, verify_index_files
from acquisition.rigfile import load_rig_file
from global_server.cli import main
from global_server.controller import SessionController
from global_server.protocol import messages as m
from global_server.protocol.control import ControlClient
from global_server.session_state import SessionState

pytestmark = pytest.mark.system
# These tests check the pipeline, not this shared CI machine's scheduling: with both cores
# busy a frame can reach sync health more than the default 500 ms after its pulse (then a
# "missing" alarm and a late frame, seen in CI), so frames may take 2.5 s here.
SYNC_SECTION = "\n[sync]\nskew_alarm_ms = 3.0\nframe_wait_ms = 2500.0\n"


def test_a_session_over_two_daemon_processes(tmp_path: pathlib.Path) -> None:
    assert main(["sim", "rig", "--cameras", "4", "--hosts", "2", "--out", str(tmp_path)]) == 0
    rig_path = tmp_path / "RIG.toml"
    text = rig_path.read_text().replace(
        'source = "pattern"', 'source = "pattern"\nwidth = 64\nheight = 48', 1
    )
    rig_path.write_text(text + SYNC_SECTION)
    rig = load_rig_file(rig_path)
    env = {**os.environ, "PYTHONPATH": str(pathlib.Path(__file__).resolve().parents[1])}
    with SessionController(rig, tmp_path / "global", drain_timeout_s=5.0) as controller:
        daemons = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "global_server.cli",
                    "local-server",
                    "--rig",
                    str(rig_path),
                    "--host",
                    host,
                    "--ring-mb",
                    "16",
                    "--index-entries",
                    "4096",
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            for host in ("local1", "local2")
        ]
        try:
            assert controller.wait_for_hosts(60), [d.poll() for d in daemons]
            reply = controller.start(m.SessionStart("e2e", pulses=30, subject="M1"))
            assert reply.state == "recording"
            assert controller.wait_for_state([SessionState.FINALIZED, SessionState.FAILED], 60)
            assert controller.session_state is SessionState.FINALIZED
            report = controller.report("e2e")
            assert report["pulses_emitted"] == 30
            frames = {name: cam["frames"] for name, cam in report["sync"]["cameras"].items()}
            assert frames == {"cam_1": 30, "cam_2": 30, "cam_3": 30, "cam_4": 30}
            assert report["sync"]["alarms"]["missing_frame"] == 0
        finally:
            for d in daemons:
                d.terminate()
            for d in daemons:
                d.wait(20)
                d.stderr.close()


def test_sync_check_on_a_rig_of_daemon_processes(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "rig", "--cameras", "4", "--hosts", "2", "--out", str(tmp_path)]) == 0
    rig_path = tmp_path / "RIG.toml"
    text = rig_path.read_text().replace('source = "pattern"', 'source = "pattern"\nwidth = 64\nheight = 48', 1)
    rig_path.write_text(text + SYNC_SECTION)
    capsys.readouterr()
    env = {**os.environ, "PYTHONPATH": str(pathlib.Path(__file__).resolve().parents[1])}
    cmd = [sys.executable, "-m", "global_server.cli", "local-server", "--rig", str(rig_path), "--ring-mb", "16"]
    daemons = [
        subprocess.Popen([*cmd, "--host", h], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for h in ("local1", "local2")
    ]
    try:
        status = main(["sync-check", "--rig", str(rig_path), "--pulses", "30", "--state-dir", str(tmp_path / "g")])
        out = capsys.readouterr()
        assert status == 0, out.err
        assert "4 of 4 cameras passed: 30 pulses at 30 Hz, every frame in time" in out.out
    finally:
        for d in daemons:
            d.terminate()
        for d in daemons:
            d.wait(20)


def _small_sim_rig(tmp_path: pathlib.Path, cameras: int, hosts: int) -> pathlib.Path:
    assert main(["sim", "rig", "--cameras", str(cameras), "--hosts", str(hosts), "--out", str(tmp_path)]) == 0
    rig_path = tmp_path / "RIG.toml"
    text = rig_path.read_text().replace('source = "pattern"', 'source = "pattern"\nwidth = 64\nheight = 48', 1)
    rig_path.write_text(text + SYNC_SECTION)
    return rig_path


def _daemon(rig_path: pathlib.Path, host: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(pathlib.Path(__file__).resolve().parents[1])}
    cmd = [sys.executable, "-m", "global_server.cli", "local-server", "--rig", str(rig_path), "--host", host,
           "--ring-mb", "16", "--index-entries", "4096"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _rig_status(rig_path: pathlib.Path) -> m.RigStatus:
    rig = load_rig_file(rig_path)
    with ControlClient(rig.endpoints.control, name="test-operator") as client:
        reply = client.request(m.Status(), 5.0)
    assert isinstance(reply, m.RigStatus)
    return reply


def _until(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} not within {timeout_s:g} s"
        time.sleep(0.2)  # a poll of another process's state


def test_oms_session_reports_count_every_frame_of_daemon_processes(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``oms global-server`` + two ``oms local-server`` processes, driven by ``oms session``:
    the hosts' manifests (``session_report``) make the report, every frame counted."""
    rig_path = _small_sim_rig(tmp_path, 4, 2)
    rig = str(rig_path)
    server = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "global-server", "--rig", rig, "--state-dir", str(tmp_path / "g")],
        env={**os.environ, "PYTHONPATH": str(pathlib.Path(__file__).resolve().parents[1])},
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    daemons = []
    try:
        assert server.stdout.readline().startswith("global server on ")  # bound
        daemons = [_daemon(rig_path, h) for h in ("local1", "local2")]
        _until(lambda: {h.state for h in _rig_status(rig_path).hosts} == {"idle"}, 60, "both local servers registered")
        capsys.readouterr()
        # a counted session: it stops by itself after its pulses
        assert main(["session", "start", "--rig", rig, "--name", "counted", "--pulses", "30", "--subject", "M1"]) == 0
        final = ("finalized", "failed", "aborted")
        _until(lambda: _rig_status(rig_path).state in final, 60, "session 'counted' over")
        assert _rig_status(rig_path).state == "finalized"
        assert main(["session", "report", "counted", "--rig", rig, "--json", str(tmp_path / "counted.json")]) == 0
        counted = json.loads((tmp_path / "counted.json").read_text())
        assert (counted["frames_expected"], counted["frames_received"], counted["gaps"]) == (120, 120, 0)
        assert counted["problems"] == [] and counted["metadata"]["subject"] == "M1"
        assert {c["received"] for c in counted["cameras"].values()} == {30}
        # a free-running session, stopped by the operator
        assert main(["session", "start", "--rig", rig, "--name", "free"]) == 0
        _until(lambda: all(c.frames >= 15 for h in _rig_status(rig_path).hosts for c in h.cameras), 30, "frames")
        assert main(["session", "stop", "--rig", rig]) == 0
        assert main(["session", "report", "free", "--rig", rig, "--json", str(tmp_path / "free.json")]) == 0
        free = json.loads((tmp_path / "free.json").read_text())
        pulses = free["pulses_emitted"]
        assert pulses >= 15
        assert (free["frames_expected"], free["frames_received"], free["gaps"]) == (4 * pulses, 4 * pulses, 0)
    finally:
        for d in daemons:
            d.terminate()
        for d in daemons:
            d.wait(20)
        server.send_signal(signal.SIGTERM)
        server.wait(20)
        server.stdout.close()
    # each host's manifest on its volume: the rig and calibration it was sent, the index digests
    volume = load_rig_file(rig_path).volume_of("local1")
    manifest = read_manifest(volume / "free" / "local1")
    assert manifest.state == "finalized" and [c.name for c in manifest.cameras] == ["cam_1", "cam_2"]
    assert manifest.rig == file_digest(volume / "free" / "local1" / "rig.toml", volume / "free" / "local1")
    assert manifest.calibration is not None and manifest.software["openmonkeystudio"]
    assert manifest.cameras[0].serial.startswith("SIM-") and manifest.cameras[0].settings["width"] == 64
    assert verify_index_files(manifest, volume / "free" / "local1") == []
    assert all(len(c.index_files) == 1 for c in manifest.cameras)


def test_a_global_server_that_restarts_faster_than_the_heartbeat_timeout_gets_the_host_again(
    tmp_path: pathlib.Path,
) -> None:
    """The daemon never misses a beat of a server back within 1.5 s: its new connection
    (not the silence) makes it register again, so the new server can start a session."""
    rig_path = _small_sim_rig(tmp_path, 2, 1)
    rig = load_rig_file(rig_path)
    daemon = _daemon(rig_path, "local1")
    try:
        with SessionController(rig, tmp_path / "g1") as first:
            assert first.wait_for_hosts(60), daemon.poll()
        with SessionController(rig, tmp_path / "g2", drain_timeout_s=5.0) as second:  # at once
            assert second.wait_for_hosts(10), "the local server did not register with the restarted global server"
            (link,) = second.hosts()
            assert link.version == second.version  # registered (its version checked), not only probed
            assert second.start(m.SessionStart("after", pulses=15)).state == "recording"
            assert second.wait_for_state([SessionState.FINALIZED, SessionState.FAILED], 60)
            report = second.report("after")
            assert (report["frames_expected"], report["frames_received"]) == (30, 30)
    finally:
        daemon.terminate()
        daemon.wait(20)
