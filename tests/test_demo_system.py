"""``oms demo`` end to end: every part in its own process, a report of what it measured,
and nothing left running afterwards, also after Ctrl-C."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import cv2
import psutil
import pytest

from global_server.cli import main

pytestmark = pytest.mark.system

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SMALL = ["--cameras", "4", "--rate", "5", "--downscale", "4"]  # 320 x 256: the chain, not the accuracy
KEYS = {"frames_expected", "frames_received", "gaps", "trigger_indices", "poses_published", "median_error_m",
        "per_landmark_median_error_m", "latency_ms", "real_time_factor"}  # fmt: skip


def _demo(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "global_server.cli", "demo", *SMALL, *args], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)  # fmt: skip


def test_oms_demo_reports_what_it_measured_and_leaves_nothing_running(tmp_path: pathlib.Path) -> None:
    demo = _demo("--duration", "2", "--out", str(tmp_path / "out"), "--json", str(tmp_path / "r.json"), "--quiet")
    out, err = demo.communicate(timeout=110)
    assert demo.returncode == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    assert set(report) >= KEYS
    assert report["trigger_indices"] == 10  # 2 s at 5 Hz, counted on the TTL wire
    assert report["frames_expected"] == 40  # 4 cameras x 10 pulses, from the hosts' manifests
    assert 0 < report["frames_received"] <= 40
    assert report["gaps"] == 40 - report["frames_received"]
    assert 0 < report["poses_published"] <= 10
    assert set(report["per_landmark_median_error_m"]) == set(report["landmarks"])
    assert report["median_error_m"] is not None and report["median_error_m"] > 0
    assert report["latency_ms"]["p50"] > 0 and report["latency_ms"]["p99"] >= report["latency_ms"]["p50"]
    assert report["real_time_factor"] > 0
    assert report["processes_killed_at_stop"] == []
    with pytest.raises(ProcessLookupError):  # the process group is empty: every part stopped
        os.killpg(report["process_group"], 0)
    assert f"report: {tmp_path / 'r.json'}" in out
    picture = pathlib.Path(report["picture"])
    assert f"picture: {picture}" in out
    assert cv2.imread(str(picture)).shape == (2 * 256 + 32, 2 * 320, 3)  # 4 views and the caption


def test_ctrl_c_stops_every_process_the_demo_started(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "out"
    demo = _demo("--duration", "60", "--out", str(out))
    me = psutil.Process(demo.pid)
    deadline = time.monotonic() + 90
    children: list[psutil.Process] = []
    while time.monotonic() < deadline:  # until poses flow: the session is recording
        children = me.children(recursive=True)
        if any(p.stat().st_size > 0 for p in out.glob("logs/*/pose-timings.jsonl")):
            break
        assert demo.poll() is None, demo.communicate()[1]
        time.sleep(0.2)
    else:
        demo.kill()
        pytest.fail("no pose within 90 s")
    assert len(children) >= 7  # emulator, global server, 2 local servers, pose server, 2 workers
    demo.send_signal(signal.SIGINT)
    _, err = demo.communicate(timeout=60)
    assert demo.returncode == 130, err
    assert "interrupted; every process it started is stopped" in err
    alive = [p for p in children if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert alive == []


def test_bad_settings_are_one_line_errors(capsys: pytest.CaptureFixture[str], tmp_path: pathlib.Path) -> None:
    for args, message in (
        (["--cameras", "1"], "--cameras must be an integer from 2 to 62, got 1"),
        (["--rate", "0"], "--rate must be a number of Hz from 0.5 to 100, got 0.0"),
        (["--duration", "0.1"], "--duration 0.1 s at --rate 5 Hz is 0 pulse(s); the demo needs at least 2"),
        (["--downscale", "3"], "--downscale must be 1, 2, 4 or 8, got 3"),
    ):
        assert main(["demo", *args, "--out", str(tmp_path)]) == 2
        assert message in capsys.readouterr().err
