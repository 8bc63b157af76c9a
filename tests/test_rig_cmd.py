"""``oms rig check``: summary, calibration cross-check, exit status and one-line errors."""

from __future__ import annotations

import pathlib
import re

import pytest

from global_server import cli
from inference.geometry import studio_rig

REPO = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE_RIG = REPO / "deploy" / "rigs" / "paper-62cam-6host.toml"
EXAMPLE_CALIBRATION = REPO / "deploy" / "rigs" / "paper-62cam.calibration.toml"

SMALL_RIG = """\
{calibration}
[defaults.camera]
backend = "sim"

[[host]]
name = "solo"
address = "127.0.0.1"

[[camera]]
name = "cam_1"
serial = "SIM-1"
host = "solo"

[[camera]]
name = "cam_2"
serial = "SIM-2"
host = "solo"
backend = "aravis"
address = "127.0.0.2"

[trigger]
device = "sim"
host = "solo"
rate_hz = 25

[storage]
volume = "/tmp/oms-ring"
encoding = "raw"
mode = "ring"

[endpoints]
control = "tcp://127.0.0.1:5550"
telemetry = "tcp://127.0.0.1:5551"
pose_stream = "tcp://127.0.0.1:5552"
"""


def _small_rig(tmp_path: pathlib.Path, calibration: str = "") -> pathlib.Path:
    path = tmp_path / "rig.toml"
    path.write_text(SMALL_RIG.format(calibration=calibration))
    return path


def test_example_rig_checks_out(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["rig", "check", str(EXAMPLE_RIG)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    lines = out.splitlines()
    assert lines[0] == f"{EXAMPLE_RIG}: ok, 62 cameras on 6 hosts"
    assert lines[1] == "  local1 (10.0.1.1): 11 cameras (cam_1 .. cam_11)"
    assert lines[6] == "  local6 (10.0.1.6): 10 cameras (cam_53 .. cam_62)"
    assert "backends: harvesters 62" in lines
    assert "trigger: agilent33120a on local1 port /dev/ttyS0, 30 Hz, duty cycle 0.5" in lines
    assert "storage: /srv/oms/ring, record mode, jpeg q90" in lines
    assert lines[-1] == f"calibration: {EXAMPLE_CALIBRATION}: 62 cameras, names match"


def test_small_rig_summary_without_calibration(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _small_rig(tmp_path)
    assert cli.main(["rig", "check", str(path)]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"{path}: ok, 2 cameras on 1 host",
        "  solo (127.0.0.1): 2 cameras (cam_1 .. cam_2)",
        "backends: sim 1, aravis 1",
        "trigger: sim on solo, 25 Hz, duty cycle 0.5",
        "storage: /tmp/oms-ring, ring mode, raw",
        "endpoints: control tcp://127.0.0.1:5550, telemetry tcp://127.0.0.1:5551, pose stream tcp://127.0.0.1:5552",
        "calibration: none given, camera names not cross-checked",
    ]


def test_calibration_option_overrides_the_rig_files_key(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    studio_rig(2).save(tmp_path / "two.toml")
    path = _small_rig(tmp_path, calibration='calibration = "absent.toml"')
    assert cli.main(["rig", "check", str(path), "--calibration", str(tmp_path / "two.toml")]) == 0
    assert (
        capsys.readouterr().out.splitlines()[-1]
        == f"calibration: {tmp_path / 'two.toml'}: 2 cameras, names match"
    )


def test_name_mismatch_exits_2_with_one_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    studio_rig(3).save(tmp_path / "three.toml")
    path = _small_rig(tmp_path, calibration='calibration = "three.toml"')
    assert cli.main(["rig", "check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == (
        f"oms rig: error: {path}: camera names differ from the calibration {tmp_path / 'three.toml'}: "
        "not in the rig: 'cam_3'\n"
    )


def test_bad_rig_exits_2_with_one_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(
        SMALL_RIG.format(calibration="").replace(
            'serial = "SIM-2"', 'serial = "SIM-2"\nexposure = 10'
        )
    )
    assert cli.main(["rig", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(
        re.escape(
            f"oms rig: error: {path}: camera[1] 'cam_2': unknown key 'exposure' (did you mean 'exposure_us'?)"
        )
        + "\n",
        err,
    )


def test_bad_calibration_file_exits_2(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _small_rig(tmp_path, calibration='calibration = "missing.toml"')
    assert cli.main(["rig", "check", str(path)]) == 2
    assert (
        capsys.readouterr().err
        == f"oms rig: error: {tmp_path / 'missing.toml'}: no such calibration file\n"
    )


def test_missing_rig_file_exits_2(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["rig", "check", str(tmp_path / "nope.toml")]) == 2
    assert (
        capsys.readouterr().err == f"oms rig: error: {tmp_path / 'nope.toml'}: no such rig file\n"
    )


def test_rig_needs_an_action(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["rig"])
    assert exit_info.value.code == 2
    assert "the following arguments are required: ACTION" in capsys.readouterr().err
