"""Calibration files from the bad-input sweep: not camera matrices, reserved names, absurd
numbers, hostile nesting, devices and FIFOs. Each is one CalibrationError naming the file."""

from __future__ import annotations

import os
import pathlib
import re
import stat

import numpy as np
import pytest

from inference.geometry import Camera
from inference.geometry.calibration_file import CalibrationError, load_calibration, save_calibration

GOOD = {
    "size": "[1280.0, 1024.0]",
    "matrix": "[[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]",
    "distortions": "[-0.1, 0.01, 0.0, 0.0]",
    "rotation": "[0.0, 0.0, 0.0]",
    "translation": "[0.0, 0.0, 2.0]",
}


def _write(path: pathlib.Path, table_key: str = "cam_3", **overrides: str) -> pathlib.Path:
    fields = {**GOOD, **overrides}
    path.write_text(f"[{table_key}]\n" + "".join(f"{k} = {v}\n" for k, v in fields.items()))
    return path


def _fails(path: pathlib.Path, message: str) -> None:
    with pytest.raises(CalibrationError, match=f"^{re.escape(f'{path}: {message}')}$"):
        load_calibration(path)


NOT_A_CAMERA_MATRIX = "key 'matrix' is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: got rows "


@pytest.mark.parametrize(
    ("matrix", "rows"),
    [
        ("[[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 2.0]]", "[0.0, 787.0, 512.0] and [0.0, 0.0, 2.0]"),
        ("[[787.0, 0.0, 640.0], [3.0, 787.0, 512.0], [0.0, 0.0, 1.0]]", "[3.0, 787.0, 512.0] and [0.0, 0.0, 1.0]"),
        ("[[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.1, 0.0, 1.0]]", "[0.0, 787.0, 512.0] and [0.1, 0.0, 1.0]"),
        (
            "[[787.0, 0.0, 0.0], [0.0, 787.0, 0.0], [640.0, 512.0, 1.0]]",
            "[0.0, 787.0, 0.0] and [640.0, 512.0, 1.0] (it looks transposed)",
        ),
    ],
    ids=["bottom-row", "lower-left", "lower-row", "transposed"],
)
def test_a_matrix_that_is_not_a_camera_matrix_names_camera_and_key(
    tmp_path: pathlib.Path, matrix: str, rows: str
) -> None:
    path = _write(tmp_path / "c.toml", matrix=matrix)
    _fails(path, f"camera 'cam_3': {NOT_A_CAMERA_MATRIX}{rows}")


def test_camera_model_refuses_a_non_camera_matrix_too() -> None:
    with pytest.raises(ValueError, match=r"^camera 'c': matrix must be \[\[fx, s, cx\], \[0, fy, cy\], \[0, 0, 1\]\], got rows \[0\.0, 5\.0, 4\.0\] and \[3\.0, 4\.0, 1\.0\]$"):
        Camera("c", (640, 480), [[5.0, 0, 0], [0, 5.0, 4.0], [3.0, 4.0, 1.0]], [0.0] * 4, [0.0] * 3, [0.0] * 3)


def test_a_camera_named_metadata_is_refused(tmp_path: pathlib.Path) -> None:
    path = _write(tmp_path / "c.toml", name='"metadata"')
    _fails(path, "camera 'metadata': a camera may not be named 'metadata': that table holds metadata")


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("rotation", "[1e300, 0.0, 0.0]", "key 'rotation' holds 1e+300 at [0], beyond any real calibration (at most 1e+09 in magnitude)"),
        ("rotation", "[1e300, 1e300, 1e300]", "key 'rotation' holds 1e+300 at [0], beyond any real calibration (at most 1e+09 in magnitude)"),
        ("translation", "[0.0, 0.0, " + "9" * 4000 + "]", "key 'translation' holds an integer of 4000 digits at [2], beyond any real calibration (at most 1e+09 in magnitude)"),
        ("size", "[1280, " + "1" * 400 + "]", "key 'size' holds an integer of 400 digits at [1], beyond any real calibration (at most 1e+09 in magnitude)"),
        ("matrix", "[[1e12, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]", "key 'matrix' holds 1e+12 at [0][0], beyond any real calibration (at most 1e+09 in magnitude)"),
    ],
)
def test_absurd_numbers_name_file_camera_and_key(tmp_path: pathlib.Path, key: str, value: str, message: str) -> None:
    path = _write(tmp_path / "c.toml", **{key: value})
    _fails(path, f"camera 'cam_3': {message}")


def test_an_integer_too_long_to_parse_names_table_and_line(tmp_path: pathlib.Path) -> None:
    path = _write(tmp_path / "c.toml", "cam_7", translation="[0.0, 0.0, " + "7" * 5000 + "]")
    _fails(path, "a number too long to be a setting (table 'cam_7', line 6)")


def test_deeply_nested_toml_is_one_error(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[cam_1]\nmatrix = " + "[" * 100_000 + "]" * 100_000 + "\n")
    _fails(path, "not a valid calibration file: arrays or tables nested too deeply")


def test_a_character_device_is_refused_without_reading_it() -> None:
    # /dev/zero would otherwise be read until memory runs out.
    _fails(pathlib.Path("/dev/zero"), "not a regular file (a calibration file is read from a file, not a device or pipe)")


@pytest.mark.timeout(10)
def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path: pathlib.Path) -> None:
    fifo = tmp_path / "calibration.toml"
    os.mkfifo(fifo)
    _fails(fifo, "not a regular file (a calibration file is read from a file, not a device or pipe)")


def test_an_oversized_file_is_refused(tmp_path: pathlib.Path) -> None:
    path = _write(tmp_path / "c.toml")
    with path.open("ab") as f:
        f.truncate(17 * 1024 * 1024)  # sparse: costs no disk
    _fails(path, f"{17 * 1024 * 1024} bytes is too large for a calibration file (at most 16 MiB)")


# -- saving goes through the shared atomic writer ----------------------------------------


def _camera() -> Camera:
    return Camera("c", (640, 480), [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], [0.0] * 4, [0.0] * 3, [0.0, 0.0, 2.0])


def test_save_never_follows_a_planted_symlink(tmp_path: pathlib.Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    target = tmp_path / "calibration.toml"
    # The old writer opened this predictable name and followed the link.
    os.symlink(victim, f"{target}.tmp-{os.getpid()}")
    save_calibration([_camera()], target)
    assert victim.read_text() == "precious"
    assert load_calibration(target)[0].name == "c"


def test_saved_calibration_has_the_usual_mode(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "calibration.toml"
    previous = os.umask(0o022)
    try:
        save_calibration([_camera()], target)
    finally:
        os.umask(previous)
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.toml"]
    np.testing.assert_array_equal(load_calibration(target)[0].tvec, [0.0, 0.0, 2.0])
