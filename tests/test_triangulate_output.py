"""``oms triangulate``'s output goes through the shared atomic writer: never over a device
node or FIFO, the usual file mode, and a plain message for a folder that does not exist."""

from __future__ import annotations

import os
import pathlib
import stat

import numpy as np
import pytest

from global_server import cli
from inference.geometry import studio_rig
from inference.geometry.triangulation_synthetic import synthetic_detections


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[pathlib.Path, pathlib.Path]:
    folder = tmp_path_factory.mktemp("inputs")
    rig = studio_rig(4)
    rig.save(folder / "calibration.toml")
    data = synthetic_detections(rig, 2, seed=3, noise_px=0.5, outlier_fraction=0.0)
    np.savez(folder / "detections.npz", points2d=data.points2d)
    return folder / "calibration.toml", folder / "detections.npz"


def _run(inputs, output, capsys) -> tuple[int, str]:
    calibration, detections = inputs
    status = cli.main(["triangulate", str(calibration), str(detections), "-o", str(output)])
    return status, capsys.readouterr().err


def test_a_device_node_is_not_replaced(inputs, null_device: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    # `-o /dev/null` as root used to replace the device node with a regular file; the test
    # aims at a null device of its own when root, so a regression cannot break /dev/null.
    node = null_device
    before = os.lstat(node)
    status, err = _run(inputs, node, capsys)
    assert status == 2
    assert err == (
        f"oms triangulate: error: cannot write {str(node)!r}: it exists and is a character device; "
        "an output replaces only a regular file\n"
    )
    after = os.lstat(node)
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


@pytest.mark.timeout(20)
def test_a_fifo_is_not_replaced(inputs, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "poses.npz"
    os.mkfifo(fifo)
    status, err = _run(inputs, fifo, capsys)
    assert status == 2 and "it exists and is a FIFO" in err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_a_missing_folder_names_no_temporary_file(inputs, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "absent" / "poses.npz"
    status, err = _run(inputs, out, capsys)
    assert status == 2
    assert err == (
        f"oms triangulate: error: cannot write {str(out)!r}: folder {str(out.parent)!r} does not exist\n"
    )


def test_the_output_has_the_usual_mode(inputs, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "poses.npz"
    previous = os.umask(0o022)
    try:
        status, _ = _run(inputs, out, capsys)
    finally:
        os.umask(previous)
    assert status == 0 and stat.S_IMODE(out.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["poses.npz"]
    with np.load(out) as written:
        assert written["points3d"].shape == (2, 13, 3)
