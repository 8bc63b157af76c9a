"""``oms session start/stop/report``, ``oms status``, ``oms sessions list`` against a
controller with simulated local servers (real ZeroMQ peers), and ``oms global-server``."""

from __future__ import annotations

import json
import pathlib
import signal
import subprocess
import sys
from collections.abc import Iterator

import cv2
import pytest

from acquisition.local_server.sim_local_server import SimLocalServer
from global_server.cli import main
from global_server.controller import SessionController
from global_server.protocol.curve import init_keys, load_server_keys
from global_server.sim_studio import WIRE_FILE, load_sim_rig, write_sim_rig

pytestmark = pytest.mark.system


@pytest.fixture
def rig_with_keys(tmp_path: pathlib.Path) -> Iterator[pathlib.Path]:
    rig = load_sim_rig(tmp_path, 4, 2, skew_alarm_ms=3.0)
    keys = tmp_path / "keys"  # beside the rig: the commands' default
    init_keys(keys)
    controller = SessionController(rig, tmp_path / "global", keys=load_server_keys(keys))
    hosts = [
        SimLocalServer(
            rig.endpoints.control,
            h,
            [c.name for c in rig.cameras_on(h)],
            f"ipc://{tmp_path / WIRE_FILE}",
            tmp_path / "volume" / h,
            owns_trigger=h == "local1",
            keys=keys,
            software_version=controller.version,
        )
        for h in ("local1", "local2")
    ]
    assert controller.wait_for_hosts(10)
    yield rig.path
    for h in hosts:
        h.close()
    controller.close()


def test_start_status_stop_report_and_list(
    rig_with_keys: pathlib.Path, tmp_path: pathlib.Path, capsys
) -> None:
    rig = str(rig_with_keys)
    assert (
        main(
            [
                "session",
                "start",
                "--rig",
                rig,
                "--name",
                "day1",
                "--duration",
                "30",
                "--subject",
                "M7",
            ]
        )
        == 0
    )
    assert "session day1: recording (2 hosts, 4 cameras)" in capsys.readouterr().out
    assert main(["status", "--rig", rig]) == 0
    out = capsys.readouterr().out
    assert "session: day1 (recording)" in out and "local2" in out and "cam_4" in out
    assert main(["session", "stop", "--rig", rig]) == 0
    out = capsys.readouterr().out
    assert "session day1: finalized" in out and "subject M7" in out
    report_json, plot = tmp_path / "r.json", tmp_path / "r.png"
    assert (
        main(
            [
                "session",
                "report",
                "day1",
                "--rig",
                rig,
                "--json",
                str(report_json),
                "--plot",
                str(plot),
            ]
        )
        == 0
    )
    assert "session day1: finalized" in capsys.readouterr().out
    report = json.loads(report_json.read_text())
    assert {"frames_expected", "frames_received", "gaps", "cameras", "folders", "state"} <= set(
        report
    )
    assert report["state"] == "finalized" and set(report["folders"]) == {"local1", "local2"}
    assert set(report["cameras"]["cam_1"]) >= {"expected", "received", "gaps"}
    assert report["frames_received"] == report["frames_expected"] > 0
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[1] == 1200 and image.shape[0] > 4 * 26
    assert main(["sessions", "list", "--rig", rig]) == 0
    assert capsys.readouterr().out == "day1\n"
    assert main(["session", "report", "nope", "--rig", rig]) == 2
    assert "no report of session 'nope' (sessions with one: day1)" in capsys.readouterr().err


def test_a_key_the_server_does_not_allow_starts_nothing(
    rig_with_keys: pathlib.Path, tmp_path: pathlib.Path, capsys, monkeypatch
) -> None:
    stranger = tmp_path / "stranger"
    init_keys(stranger)
    (stranger / "server.key").write_bytes(
        (rig_with_keys.parent / "keys" / "server.key").read_bytes()
    )
    monkeypatch.setenv("OMS_CONTROL_TIMEOUT_S", "1")
    argv = [
        "session",
        "start",
        "--rig",
        str(rig_with_keys),
        "--name",
        "x",
        "--pulses",
        "5",
        "--keys",
        str(stranger),
    ]
    assert main(argv) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            "within 1 s: it is not running, or it does not allow this client's key; nothing was done"
        )
    )
    assert not (rig_with_keys.parent / "global" / "x").exists()


def test_operator_errors_exit_2(tmp_path: pathlib.Path, capsys) -> None:
    rig = str(write_sim_rig(tmp_path, 2, 1))
    assert main(["session", "start", "--rig", rig, "--name", "x", "--duration", "0"]) == 2
    assert "--duration must be > 0 seconds, got 0.0" in capsys.readouterr().err
    assert main(["status", "--rig", rig, "--interval", "0"]) == 2
    assert "--interval must be > 0 seconds, got 0.0" in capsys.readouterr().err
    assert main(["status", "--rig", rig, "--keys", str(tmp_path / "none")]) == 2
    assert "no such key file" in capsys.readouterr().err


def test_oms_global_server_runs_until_sigterm(tmp_path: pathlib.Path) -> None:
    rig = write_sim_rig(tmp_path, 2, 1)
    process = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "global-server", "--rig", str(rig), "--state-dir", str(tmp_path / "g")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = process.stdout.readline()  # the handshake: it prints once bound
        assert line.startswith("global server on ipc://") and "no authentication" in line
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(20) == 0
        process.stdout.close()
        process.stderr.close()
