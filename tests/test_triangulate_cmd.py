"""``oms triangulate`` end to end on files in tmp_path, and its bad inputs."""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

from global_server import cli
from inference.geometry import Rig, studio_rig
from inference.geometry.triangulation_synthetic import MACAQUE_TEMPLATE_M, synthetic_detections

N_FRAMES = 12


@pytest.fixture(scope="module")
def rig() -> Rig:
    return studio_rig(8)


@pytest.fixture
def calibration(tmp_path: pathlib.Path, rig: Rig) -> pathlib.Path:
    path = tmp_path / "calibration.toml"
    rig.save(path)
    return path


@pytest.fixture(scope="module")
def data(rig: Rig):
    return synthetic_detections(rig, N_FRAMES, seed=30, noise_px=1.0, outlier_fraction=0.1)


def _run(*argv: str) -> int:
    return cli.main(["triangulate", *map(str, argv)])


def test_triangulates_files(
    tmp_path: pathlib.Path, calibration: pathlib.Path, data, capsys: pytest.CaptureFixture[str]
) -> None:
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=data.points2d)
    out = tmp_path / "poses.npz"
    assert _run(calibration, detections, "-o", out) == 0
    stdout = capsys.readouterr().out
    assert stdout.startswith(f"triangulated {N_FRAMES} frames x 13 landmarks from 8 views: ")
    assert stdout.rstrip().endswith(f"-> {out}")
    with np.load(out) as written:
        assert written["points3d"].shape == (N_FRAMES, 13, 3)
        assert written["n_inliers"].shape == written["reprojection_error"].shape == (N_FRAMES, 13)
        errors = np.linalg.norm(written["points3d"] - data.points3d, axis=-1)
        assert np.nanmedian(errors) < 0.005
        assert list(written["camera_names"]) == [f"cam_{i}" for i in range(1, 9)]


def test_camera_names_and_confidence_are_honoured(
    tmp_path: pathlib.Path, calibration: pathlib.Path, rig: Rig, data
) -> None:
    order = [5, 1, 0, 7, 3, 2, 6, 4]
    confidence = np.ones(data.points2d.shape[:3])
    corrupted = data.points2d.copy()
    corrupted[:, 0] += 12.0  # rig view 0 biased, but trusted not at all
    confidence[:, 0] = 0.0
    detections = tmp_path / "shuffled.npz"
    np.savez(
        detections,
        points2d=corrupted[:, order],
        confidence=confidence[:, order],
        camera_names=np.array([rig.names[i] for i in order]),
    )
    reference = tmp_path / "reference.npz"
    dropped = data.points2d.copy()
    dropped[:, 0] = np.nan
    plain = tmp_path / "plain.npz"
    np.savez(plain, points2d=dropped)
    assert _run(calibration, detections, "-o", tmp_path / "out.npz", "--threshold-px", "30") == 0
    assert _run(calibration, plain, "-o", reference, "--threshold-px", "30") == 0
    with np.load(tmp_path / "out.npz") as got, np.load(reference) as expected:
        # Another view order draws the same hypotheses in another order: equal to rounding.
        np.testing.assert_allclose(got["points3d"], expected["points3d"], atol=1e-6)
        assert list(got["camera_names"]) == [rig.names[i] for i in order]


def test_refine_writes_refined_poses(
    tmp_path: pathlib.Path, calibration: pathlib.Path, rig: Rig
) -> None:
    # Refinement assumes motion: a walk at 30 cm/s (1 cm a frame), limbs rigid.
    walk = (
        MACAQUE_TEMPLATE_M[None] + np.array([0.01, 0.004, 0.0]) * np.arange(N_FRAMES)[:, None, None]
    )
    data = synthetic_detections(
        rig, N_FRAMES, seed=31, noise_px=2.0, outlier_fraction=0.1, points3d=walk
    )
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=data.points2d)
    out = tmp_path / "refined.npz"
    assert _run(calibration, detections, "-o", out, "--refine") == 0
    assert _run(calibration, detections, "-o", tmp_path / "raw.npz") == 0
    with np.load(out) as refined, np.load(tmp_path / "raw.npz") as raw:
        assert refined["points3d"].shape == (N_FRAMES, 13, 3)
        assert not np.allclose(refined["points3d"], raw["points3d"])
        errors = np.linalg.norm(refined["points3d"] - walk, axis=-1)
        assert np.nanmedian(errors) < 0.005


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err.rstrip("\n")


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        (
            {"points2d": np.zeros((8, 13, 2))},
            r"points2d must be numbers of shape \(F, V, J, 2\), got float64 \(8, 13, 2\)",
        ),
        (
            {"points2d": np.zeros((2, 7, 13, 2))},
            r"points2d has 7 views \(axis -3\), expected 8 \(the rig's cameras\)",
        ),
        (
            {"points2d": np.zeros((2, 2, 13, 2)), "camera_names": np.array(["cam_1", "cam_9"])},
            r"unknown camera name\(s\) 'cam_9'; the calibration has 'cam_1', .*'cam_8'",
        ),
        (
            {"points2d": np.zeros((2, 8, 13, 2)), "confidence": np.ones((2, 8))},
            r"confidence must have shape \(2, 8, 13\) \(points2d without its last axis\), got \(2, 8\)",
        ),
        ({"points": np.zeros((2, 8, 13, 2))}, r"no points2d array; it has points"),
        (
            {"points2d": np.zeros((2, 8, 13, 2)), "confidences": np.ones((2, 8, 13))},
            r"unknown array\(s\) 'confidences'; expected points2d, confidence, camera_names",
        ),
        (
            {"points2d": np.zeros((2, 8, 13, 2)), "camera_name": np.array(["cam_1"] * 8)},
            r"unknown array\(s\) 'camera_name'; expected points2d, confidence, camera_names",
        ),
    ],
)
def test_bad_detections_exit_2_with_one_line(
    tmp_path: pathlib.Path,
    calibration: pathlib.Path,
    capsys: pytest.CaptureFixture[str],
    arrays: dict,
    message: str,
) -> None:
    detections = tmp_path / "bad.npz"
    np.savez(detections, **arrays)
    out = tmp_path / "out.npz"
    assert _run(calibration, detections, "-o", out) == 2
    line = _error_line(capsys)
    # File-level problems name the file first; the others are triangulate()'s own message.
    assert re.fullmatch(
        r"oms triangulate: error: (" + re.escape(str(detections)) + ": )?" + message, line
    ), line
    assert not out.exists()


def test_never_overwrites_an_input(
    tmp_path: pathlib.Path, calibration: pathlib.Path, data, capsys: pytest.CaptureFixture[str]
) -> None:
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=data.points2d)
    before = detections.read_bytes()
    assert _run(calibration, detections, "-o", detections) == 2
    assert _error_line(capsys) == (
        f"oms triangulate: error: output {str(detections)!r} is an input file; refusing to overwrite it"
    )
    assert detections.read_bytes() == before
    assert _run(calibration, detections, "-o", calibration) == 2
    capsys.readouterr()


def test_bad_threshold_and_missing_files(
    tmp_path: pathlib.Path, calibration: pathlib.Path, data, capsys: pytest.CaptureFixture[str]
) -> None:
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=data.points2d)
    assert _run(calibration, detections, "-o", tmp_path / "o.npz", "--threshold-px", "-3") == 2
    assert (
        _error_line(capsys)
        == "oms triangulate: error: threshold_px must be a finite number > 0, got -3.0"
    )
    assert _run(calibration, tmp_path / "absent.npz", "-o", tmp_path / "o.npz") == 2
    assert "absent.npz" in _error_line(capsys)
    not_npz = tmp_path / "text.npz"
    not_npz.write_text("hello")
    assert _run(calibration, not_npz, "-o", tmp_path / "o.npz") == 2
    assert "text.npz" in _error_line(capsys)
    assert not (tmp_path / "o.npz").exists()
