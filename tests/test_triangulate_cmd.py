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
    read, summary = capsys.readouterr().out.splitlines()
    assert read == f"read {detections}: used points2d"
    assert summary.startswith(f"triangulated {N_FRAMES} frames x 13 landmarks from 8 views: ")
    assert summary.endswith(f"-> {out}")
    with np.load(out) as written:
        assert written["points3d"].shape == (N_FRAMES, 13, 3)
        for key in ("n_inliers", "n_present", "reprojection_error_inliers", "reprojection_error_present"):
            assert written[key].shape == (N_FRAMES, 13), key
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
    assert _run(calibration, detections, "-o", tmp_path / "out.npz", "--threshold-mrad", "40") == 0
    assert _run(calibration, plain, "-o", reference, "--threshold-mrad", "40") == 0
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
            r"points2d must have shape \(F, V, J, 2\) or \(F, V, A, J, 2\), got \(8, 13, 2\)",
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
            r"unknown array\(s\) 'confidences' \(did you mean 'confidence'\?\); expected points2d, "
            r"confidence, visible, camera_names \(and the other arrays of oms sim render's ground_truth.npz\)",
        ),
        (
            {"points2d": np.zeros((2, 8, 13, 2)), "camera_name": np.array(["cam_1"] * 8)},
            r"unknown array\(s\) 'camera_name' \(did you mean 'camera_names'\?\); expected points2d, "
            r"confidence, visible, camera_names \(and the other arrays of oms sim render's ground_truth.npz\)",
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
    assert _run(calibration, detections, "-o", tmp_path / "o.npz", "--threshold-mrad", "-3") == 2
    assert (
        _error_line(capsys)
        == "oms triangulate: error: threshold_mrad must be a finite number > 0, got -3.0"
    )
    assert _run(calibration, tmp_path / "absent.npz", "-o", tmp_path / "o.npz") == 2
    assert "absent.npz" in _error_line(capsys)
    not_npz = tmp_path / "text.npz"
    not_npz.write_text("hello")
    assert _run(calibration, not_npz, "-o", tmp_path / "o.npz") == 2
    assert "text.npz" in _error_line(capsys)
    assert not (tmp_path / "o.npz").exists()


def _ground_truth_like(data, n_animals: int) -> dict[str, np.ndarray]:
    """The arrays of oms sim render's ground_truth.npz (export.py) for ``n_animals``."""
    points2d = np.stack([data.points2d + 40.0 * a for a in range(n_animals)], axis=2)  # (F, V, A, J, 2)
    visible = np.isfinite(points2d[..., 0])
    arrays = {
        "points2d": points2d[:, :, 0],
        "visible": visible[:, :, 0],
        "points3d": data.points3d,
        "camera_names": np.array([f"cam_{i}" for i in range(1, 9)]),
        "fps": np.array(30.0),
    }
    if n_animals > 1:
        arrays |= {"points2d_all": points2d, "visible_all": visible}
    return arrays


def test_ground_truth_visible_is_honoured(
    tmp_path: pathlib.Path, calibration: pathlib.Path, data, capsys: pytest.CaptureFixture[str]
) -> None:
    # Before: `visible` was ignored and occluded landmarks were triangulated from every view.
    arrays = _ground_truth_like(data, 1)
    arrays["visible"][:, 1:, 0] = False  # the nose is visible in one view only
    detections = tmp_path / "ground_truth.npz"
    np.savez(detections, **arrays)
    out = tmp_path / "out.npz"
    assert _run(calibration, detections, "-o", out) == 0
    read = capsys.readouterr().out.splitlines()[0]
    assert read == f"read {detections}: used points2d, visible, camera_names; ignored fps, points3d"
    with np.load(out) as written:
        assert not written["valid"][:, 0].any()
        np.testing.assert_array_equal(written["n_present"], arrays["visible"].sum(axis=1))


def test_every_animal_of_a_two_animal_scene(
    tmp_path: pathlib.Path, calibration: pathlib.Path, rig: Rig, data, capsys: pytest.CaptureFixture[str]
) -> None:
    # Before: only the first animal (points2d) was triangulated, silently.
    arrays = _ground_truth_like(data, 2)
    detections = tmp_path / "ground_truth.npz"
    np.savez(detections, **arrays)
    out = tmp_path / "out.npz"
    assert _run(calibration, detections, "-o", out) == 0
    read, summary = capsys.readouterr().out.splitlines()
    assert read == (
        f"read {detections}: used points2d_all, visible_all, camera_names; "
        "ignored points2d, visible, fps, points3d"
    )
    assert summary.startswith(f"triangulated {N_FRAMES} frames x 2 animals x 13 landmarks from 8 views")
    with np.load(out) as written:
        assert written["points3d"].shape == (N_FRAMES, 2, 13, 3)
        assert written["valid"].shape == (N_FRAMES, 2, 13)
        first = np.linalg.norm(written["points3d"][:, 0] - data.points3d, axis=-1)
        assert np.nanmedian(first) < 0.005
        assert np.isfinite(written["points3d"][:, 1]).mean() > 0.8


def _npz_bytes(**arrays: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _bad_crc(path: pathlib.Path) -> None:
    raw = bytearray(_npz_bytes(points2d=np.zeros((2, 8, 13, 2))))
    raw[200] ^= 0xFF  # inside the stored (uncompressed) array data
    path.write_bytes(bytes(raw))


def _not_npy_member(path: pathlib.Path) -> None:
    import zipfile

    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points2d.npy", "not an array")


def _huge_header(path: pathlib.Path) -> None:
    import io
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**7, 10**6, 13, 2)}
    )
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points2d.npy", header.getvalue() + b"\0" * 64)


EXPECTED = r"expected a NumPy \.npz archive \(numpy\.savez\) holding points2d"


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_bytes(b""), r"empty file; " + EXPECTED),
        (
            lambda p: p.write_text('[cam_1]\nname = "cam_1"\n'),
            r"not a \.npz archive \(File is not a zip file\); " + EXPECTED,
        ),
        (lambda p: np.save(p.with_suffix(".npy"), np.zeros(3)) or p.with_suffix(".npy").rename(p),
         r"a single \.npy array; " + EXPECTED),
        (_bad_crc, r"corrupt \.npz archive: Bad CRC-32 for file 'points2d\.npy'"),
        (_not_npy_member, r"corrupt \.npz archive: member 'points2d\.npy' is not a \.npy array"),
        (
            _huge_header,
            r"corrupt \.npz archive: member 'points2d\.npy' promises shape \(10000000, 1000000, 13, 2\) "
            r"\(2080000000000000 bytes\) but holds \d+ bytes",
        ),
    ],
)
def test_corrupt_detection_files_are_one_line_errors(
    tmp_path: pathlib.Path, calibration: pathlib.Path, capsys: pytest.CaptureFixture[str], make, message: str
) -> None:
    # Before: BadZipFile, EOFError, AttributeError and MemoryError tracebacks, and NumPy's
    # allow_pickle advice for a TOML file.
    detections = tmp_path / "detections.npz"
    make(detections)
    assert _run(calibration, detections, "-o", tmp_path / "out.npz") == 2
    line = _error_line(capsys)
    assert re.fullmatch(r"oms triangulate: error: " + re.escape(str(detections)) + ": " + message, line), line


@pytest.mark.parametrize(
    ("confidence", "message"),
    [
        (np.ones((2, 8, 13), dtype=complex), r"confidence must be real numbers, got dtype complex128"),
        (np.ones((2, 8, 13), dtype="m8[s]"), r"confidence must be real numbers, got dtype timedelta64\[s\]"),
        (
            np.where(np.arange(13) == 4, np.inf, 1.0) * np.ones((2, 8, 13)),
            r"confidence must be finite or NaN \(missing\), got inf at index \(0, 0, 4\)",
        ),
    ],
)
def test_confidence_that_is_not_a_real_finite_number_is_refused(
    tmp_path: pathlib.Path, calibration: pathlib.Path, capsys: pytest.CaptureFixture[str], confidence, message: str
) -> None:
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=np.zeros((2, 8, 13, 2)), confidence=confidence)
    assert _run(calibration, detections, "-o", tmp_path / "out.npz") == 2
    line = _error_line(capsys)
    assert re.fullmatch(r"oms triangulate: error: " + re.escape(str(detections)) + ": " + message, line), line


def test_unknown_arrays_are_an_error_and_the_skeleton_must_match(
    tmp_path: pathlib.Path, calibration: pathlib.Path, data, capsys: pytest.CaptureFixture[str]
) -> None:
    # Before: docs/geometry.md said other arrays are an error while the code ignored them.
    detections = tmp_path / "detections.npz"
    np.savez(detections, points2d=data.points2d, keypoint_scores=np.ones(3))
    assert _run(calibration, detections, "-o", tmp_path / "out.npz") == 2
    assert "unknown array(s) 'keypoint_scores'; expected points2d" in _error_line(capsys)
    np.savez(detections, points2d=data.points2d[:, :, :12])
    assert _run(calibration, detections, "-o", tmp_path / "out.npz") == 2
    assert _error_line(capsys) == (
        f"oms triangulate: error: {detections}: points2d has 12 landmarks, but --skeleton macaque has 13; "
        "pass the detector's skeleton (macaque (13), openmonkeychallenge (17), coco (17), body_25b (25)) "
        "or --skeleton none"
    )
    assert _run(calibration, detections, "-o", tmp_path / "out.npz", "--skeleton", "none") == 0
    capsys.readouterr()
    assert _run(calibration, detections, "-o", tmp_path / "out.npz", "--skeleton", "none", "--refine") == 2
    assert _error_line(capsys) == (
        "oms triangulate: error: --refine needs the skeleton's limbs; pass --skeleton "
        "(macaque, openmonkeychallenge, coco, body_25b) instead of none"
    )
