"""The sync check's judgement (pure) and ``oms sync-check --sim`` end to end (processes)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from acquisition.local_server.sim_local_server import Fault, FaultKind
from global_server.cli import main
from global_server.protocol import messages as m
from global_server.sync_check import CheckSettings, SyncCheck

PERIOD_NS = 1e9 / 30


def _batch(camera: str, indices, *, drift_ppm: float = 0.0, lag_ns: int = 0) -> m.SyncRecords:
    """Frames of pulses ``indices``: received 0.3 ms (+ ``lag_ns``) after each edge."""
    edge = [int(10**12 + k * PERIOD_NS) for k in indices]
    recs = tuple(
        m.SyncRecord(camera, k, k + 1, e + 300_000 + lag_ns, int(k * PERIOD_NS * (1 + drift_ppm * 1e-6)), e)
        for k, e in zip(indices, edge, strict=True)
    )
    return m.SyncRecords("h", "s", recs)


def _check(**batches) -> dict:
    check = SyncCheck(list(batches), CheckSettings(30, 30.0))
    for batch in batches.values():
        check.add(batch)
    return {v.camera: v for v in check.verdicts()}


def test_a_clean_burst_passes() -> None:
    v = _check(cam_1=_batch("cam_1", range(30)))["cam_1"]
    assert v.passed and v.received == 30 and v.worst_interval_error_us == pytest.approx(0, abs=1e-3)


def test_a_missing_index_fails_naming_camera_and_index() -> None:
    v = _check(cam_4=_batch("cam_4", [k for k in range(30) if k not in (17, 18, 25)]))["cam_4"]
    assert v.failures == ("cam_4: no frame for trigger index 17 (and 2 more: 17-18, 25)",)
    assert v.missing == (17, 18, 25)


def test_late_duplicate_drift_and_interval_faults_are_named() -> None:
    late = _check(cam_1=_batch("cam_1", range(30), lag_ns=900_000_000))["cam_1"]
    assert (
        late.failures[0]
        == "cam_1: frame of trigger index 0 reached its host 900 ms after its pulse (limit 500 ms), and 29 more"
    )
    drift = _check(cam_2=_batch("cam_2", range(30), drift_ppm=250))["cam_2"]
    assert drift.failures == (
        "cam_2: clock drifts +250.0 ppm against the pulses over trigger indices 0-29 (limit 100 ppm)",
    )
    check = SyncCheck(["cam_3"], CheckSettings(30, 30.0))
    check.add(_batch("cam_3", range(30)))
    check.add(_batch("cam_3", [5]))
    assert check.verdicts()[0].failures == (
        "cam_3: 1 duplicate frame(s), the first at trigger index 5",
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "drop:cam_1",
            r"^--inject 'drop:cam_1': expected KIND:CAMERA:INDEX with KIND one of drop, miss, late, drift, preflight$",
        ),
        (
            "smash:cam_1:3",
            r"^--inject 'smash:cam_1:3': unknown fault kind 'smash' \(expected one of drop, miss, late, drift, preflight\)$",
        ),
        ("drop:cam_1:x", r"^--inject 'drop:cam_1:x': INDEX must be an integer, got 'x'$"),
        ("drop:cam_1:-1", r"^--inject 'drop:cam_1:-1': INDEX must be >= 0, got -1$"),
    ],
)
def test_bad_fault_text_is_refused(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Fault.parse(text)
    assert Fault.parse("drift:cam_2:40") == Fault(FaultKind.DRIFT, "cam_2", 40)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--pulses", "10"],
            "give --sim (the simulated studio) or --rig RIG.toml (a real rig), not both or neither",
        ),
        (["--sim", "--pulses", "10"], "--sim needs --cameras N"),
        (
            ["--sim", "--cameras", "2", "--pulses", "1"],
            "--pulses must be >= 2 (intervals need two frames), got 1",
        ),
        (
            ["--sim", "--cameras", "2", "--pulses", "5", "--inject", "preflight:cam_1:0"],
            "--inject 'preflight:cam_1:0': KIND must be one of drop, miss, late, drift",
        ),
        (
            ["--sim", "--cameras", "2", "--pulses", "5", "--inject", "drop:cam_9:1"],
            "--inject names camera(s) not in the rig: cam_9 (cameras: cam_1..cam_2)",
        ),
        (
            ["--sim", "--cameras", "2", "--hosts", "3", "--pulses", "5"],
            "--hosts must be an integer from 1 to the camera count (2), got 3",
        ),
    ],
)
def test_bad_sync_check_arguments_are_operator_errors(
    argv, message, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sync-check", *argv]) == 2
    assert message in capsys.readouterr().err


def _oms(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "global_server.cli", *argv],
        capture_output=True,
        text=True,
        timeout=100,
    )


@pytest.mark.system
def test_sim_sync_check_with_a_dropped_frame_fails_naming_the_camera_and_index() -> None:
    done = _oms(
        "sync-check",
        "--sim",
        "--cameras",
        "6",
        "--hosts",
        "2",
        "--pulses",
        "90",
        "--inject",
        "drop:cam_4:37",
    )
    assert done.returncode == 1, done.stderr
    assert "FAIL cam_4: no frame for trigger index 37\n" in done.stderr
    rows = {line.split()[0]: line for line in done.stdout.splitlines() if line.startswith("cam_")}
    assert rows["cam_4"].endswith("FAIL") and rows["cam_4"].split()[3] == "89"
    assert all(rows[f"cam_{i}"].endswith("pass") for i in (1, 2, 3, 5, 6))


@pytest.mark.system
def test_sim_sync_check_passes_a_clean_studio() -> None:
    done = _oms("sync-check", "--sim", "--cameras", "4", "--hosts", "2", "--pulses", "30")
    assert done.returncode == 0, done.stderr
    assert "4 of 4 cameras passed: 30 pulses at 30 Hz, every frame in time" in done.stdout
