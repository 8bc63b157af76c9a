"""End to end: the session controller drives real local-server daemon processes
(``oms local-server``, sim cameras in pattern mode at a small frame size) on loopback."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

from acquisition.rigfile import load_rig_file
from global_server.cli import main
from global_server.controller import SessionController
from global_server.protocol import messages as m
from global_server.session_state import SessionState

pytestmark = pytest.mark.system


def test_a_session_over_two_daemon_processes(tmp_path: pathlib.Path) -> None:
    assert main(["sim", "rig", "--cameras", "4", "--hosts", "2", "--out", str(tmp_path)]) == 0
    rig_path = tmp_path / "RIG.toml"
    text = rig_path.read_text().replace(
        'source = "pattern"', 'source = "pattern"\nwidth = 64\nheight = 48', 1
    )
    # the daemon sends its sync records once a second (up to ~2 s late seen on this loaded machine)
    rig_path.write_text(text + "\n[sync]\nframe_wait_ms = 3000.0\nskew_alarm_ms = 3.0\n")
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
    rig_path.write_text(text + "\n[sync]\nframe_wait_ms = 3000.0\nskew_alarm_ms = 3.0\n")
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
