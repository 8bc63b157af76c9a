"""Robust triangulation: accuracy, degenerate cases, confidence, backends, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from inference.geometry import Camera, Rig, TriangulationResult, studio_rig, triangulate
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation_synthetic import project_detections, synthetic_detections

BACKENDS = ("numba", "numpy")
SIZE = (1280, 1024)
MATRIX = np.array([[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]])


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def rig8() -> Rig:
    return studio_rig(8)


@pytest.fixture(scope="module")
def rig16() -> Rig:
    return studio_rig(16)


def _camera(
    name: str, position: tuple[float, float, float], target: tuple[float, float, float]
) -> Camera:
    return Camera.look_at(
        name, np.array(position), np.array(target), size=SIZE, matrix=MATRIX, distortion=np.zeros(4)
    )


def _errors_mm(result: TriangulationResult, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(result.points3d - truth, axis=-1) * 1000.0


def test_noise_free_points_are_recovered_exactly(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 20, seed=1, noise_px=0.0)
    result = triangulate(data.points2d, rig8, backend=backend)
    visible = np.isfinite(data.points2d[..., 0]).sum(axis=1)
    assert result.points3d.shape == (20, 13, 3)
    assert np.all(result.valid == (visible >= 2))
    assert np.nanmax(_errors_mm(result, data.points3d)) < 1e-6
    assert np.nanmax(result.reprojection_error_inliers) < 1e-6
    np.testing.assert_array_equal(result.n_inliers[result.valid], visible[result.valid])
    np.testing.assert_array_equal(
        result.inliers, np.isfinite(data.points2d[..., 0]) & result.valid[:, None, :]
    )


def test_fisheye_rig_is_recovered_exactly(backend: str) -> None:
    rig = studio_rig(8, fisheye=True)
    data = synthetic_detections(rig, 10, seed=2, noise_px=0.0)
    result = triangulate(data.points2d, rig, backend=backend)
    assert result.valid.all()
    assert np.nanmax(_errors_mm(result, data.points3d)) < 1e-6


def test_noise_and_outliers_are_robust(rig16: Rig, backend: str) -> None:
    data = synthetic_detections(rig16, 60, seed=3, noise_px=2.0, outlier_fraction=0.2)
    result = triangulate(data.points2d, rig16, backend=backend)
    errors = _errors_mm(result, data.points3d)
    assert result.valid.all()
    assert np.median(errors) < 3.0
    assert np.percentile(errors, 99) < 10.0
    # The outliers (uniform in the image) are rejected, almost all true detections kept.
    assert not np.any(
        result.inliers & data.outliers & (np.abs(data.points2d - data.clean2d).max(-1) > 30)
    )
    kept = result.inliers[np.isfinite(data.points2d[..., 0]) & ~data.outliers]
    assert kept.mean() > 0.97
    assert 1.0 < np.median(result.reprojection_error_inliers) < 4.0


def test_single_frame_input_drops_the_frame_axis(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 3, seed=4)
    batch = triangulate(data.points2d, rig8, backend=backend)
    single = triangulate(data.points2d[1], rig8, backend=backend)
    assert single.points3d.shape == (13, 3)
    assert single.n_inliers.shape == single.reprojection_error_inliers.shape == single.valid.shape == (13,)
    assert single.inliers.shape == single.swapped.shape == (8, 13)
    np.testing.assert_allclose(single.points3d, batch.points3d[1], atol=1e-12)
    np.testing.assert_array_equal(single.inliers, batch.inliers[1])


def test_missing_views_give_nan_and_a_flag(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 1, seed=5, noise_px=0.0)
    points2d = data.points2d.copy()
    visible = np.flatnonzero(np.isfinite(points2d[0, :, 0, 0]))
    assert visible.size >= 3
    points2d[0, :, 0] = np.nan  # landmark 0: no view at all
    points2d[0, visible[1:], 1] = np.nan  # landmark 1: one view only
    points2d[0, visible[2:], 2] = np.nan  # landmark 2: exactly two views
    result = triangulate(points2d, rig8, backend=backend)
    for j in (0, 1):
        assert not result.valid[0, j]
        assert result.n_inliers[0, j] == 0
        assert np.all(np.isnan(result.points3d[0, j])) and np.isnan(result.reprojection_error_inliers[0, j])
        assert not result.inliers[0, :, j].any()
    assert result.valid[0, 2] and result.n_inliers[0, 2] == 2
    assert _errors_mm(result, data.points3d)[0, 2] < 1e-6
    everything_missing = triangulate(np.full((2, 8, 13, 2), np.nan), rig8, backend=backend)
    assert not everything_missing.valid.any() and np.isnan(everything_missing.points3d).all()
    lone = Rig([rig8[0]])
    one_camera = triangulate(data.points2d[:, :1], lone, backend=backend)
    assert not one_camera.valid.any() and np.isnan(one_camera.points3d).all()


def test_collinear_cameras(backend: str) -> None:
    # Three cameras in a row: points off their line triangulate exactly.
    row = Rig(
        [_camera(f"c{i}", (x, -2.0, 1.0), (x, 0.0, 1.0)) for i, x in enumerate((-0.5, 0.0, 0.5))]
    )
    truth = np.array([[[0.1, 0.3, 1.2], [-0.3, -0.2, 0.8]]])
    result = triangulate(project_detections(row, truth), row, backend=backend)
    assert result.valid.all()
    assert _errors_mm(result, truth).max() < 1e-6
    # Two cameras on one optical axis see a point on it along the same ray: no depth.
    axis = Rig(
        [
            _camera("front", (0.0, -1.0, 1.0), (0.0, 0.0, 1.0)),
            _camera("back", (0.0, -2.0, 1.0), (0.0, 0.0, 1.0)),
        ]
    )
    on_axis = triangulate(
        project_detections(axis, np.array([[[0.0, 0.5, 1.0]]])), axis, backend=backend
    )
    assert not on_axis.valid.any() and np.isnan(on_axis.points3d).all()


def test_zero_confidence_views_are_ignored(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 10, seed=6, noise_px=1.0)
    corrupted = data.points2d.copy()
    corrupted[:, 0] += 15.0  # view 0 is 15 px off: inside 50 mrad (39 px at f = 787), so it would count
    confidence = np.ones(corrupted.shape[:-1])
    confidence[:, 0] = 0.0
    ignored = triangulate(corrupted, rig8, confidence, threshold_mrad=50.0, backend=backend)
    dropped = corrupted.copy()
    dropped[:, 0] = np.nan
    reference = triangulate(dropped, rig8, threshold_mrad=50.0, backend=backend)
    np.testing.assert_allclose(ignored.points3d, reference.points3d, atol=1e-12)
    assert not ignored.inliers[:, 0].any()
    counted = triangulate(corrupted, rig8, threshold_mrad=50.0, backend=backend)
    assert counted.inliers[:, 0][np.isfinite(corrupted[:, 0, :, 0])].all()


def test_confidence_weights_the_refit(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 10, seed=7, noise_px=0.0)
    biased = data.points2d.copy()
    biased[:, 0, :, 0] += 6.0  # one view biased, still an inlier
    trusted = np.ones(biased.shape[:-1])
    doubted = trusted.copy()
    doubted[:, 0] = 0.05
    full = _errors_mm(triangulate(biased, rig8, trusted, backend=backend), data.points3d)
    low = _errors_mm(triangulate(biased, rig8, doubted, backend=backend), data.points3d)
    seen = np.isfinite(biased[:, 0, :, 0])
    assert np.all(low[seen] < full[seen])


def test_camera_names_pick_and_order_views(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 5, seed=8, noise_px=1.0, outlier_fraction=0.1)
    reference = triangulate(data.points2d, rig8, backend=backend)
    order = np.array([3, 0, 7, 1, 6, 2, 5, 4])
    names = [rig8.names[i] for i in order]
    shuffled = triangulate(data.points2d[:, order], rig8, camera_names=names, backend=backend)
    assert shuffled.camera_names == tuple(names)
    assert reference.camera_names == tuple(rig8.names)
    np.testing.assert_allclose(shuffled.points3d, reference.points3d, atol=1e-6)
    # A subset of the rig's cameras, by name.
    subset = triangulate(data.points2d[:, :5], rig8, camera_names=rig8.names[:5], backend=backend)
    assert subset.inliers.shape == (5, 5, 13)


def test_backends_agree() -> None:
    rig = studio_rig(12)
    data = synthetic_detections(
        rig, 40, seed=9, noise_px=2.0, outlier_fraction=0.2, swap_fraction=0.25
    )
    rng = np.random.default_rng(9)
    points2d = data.points2d.copy()
    points2d[rng.random(points2d.shape[:3]) < 0.1] = np.nan
    confidence = rng.uniform(0.2, 1.0, points2d.shape[:3])
    confidence[rng.random(confidence.shape) < 0.05] = 0.0
    for options in (
        {"skeleton": MACAQUE},
        {"skeleton": MACAQUE, "min_inliers": 3, "threshold_mrad": 12.0},
        {"skeleton": MACAQUE, "mode": "dlt"},
    ):
        compiled = triangulate(points2d, rig, confidence, backend="numba", **options)
        plain = triangulate(points2d, rig, confidence, backend="numpy", **options)
        np.testing.assert_allclose(plain.points3d, compiled.points3d, atol=1e-9)
        for name in ("reprojection_error_inliers", "reprojection_error_present"):
            np.testing.assert_allclose(getattr(plain, name), getattr(compiled, name), atol=1e-7)
        for name in ("n_inliers", "n_present", "inliers", "valid", "swapped"):
            np.testing.assert_array_equal(getattr(plain, name), getattr(compiled, name), err_msg=name)
        assert compiled.swapped.any(), options


def test_pose2sim_calibration_round_trip(shared_data, backend: str) -> None:
    rig = Rig.load(shared_data / "pose2sim_demo_calib_scene.toml")
    centers = rig.centers
    axes = np.stack([cam.rotation[2] for cam in rig])
    # The point nearest every optical axis: what the cameras look at.
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    target = np.linalg.solve(projectors.sum(0), np.einsum("vij,vj->i", projectors, centers))
    rng = np.random.default_rng(10)
    candidates = target + rng.uniform(-0.6, 0.6, (400, 3))
    clean = project_detections(rig, candidates[None])[0]  # (V, N, 2)
    seen_by_all = np.isfinite(clean[..., 0]).all(axis=0)
    assert seen_by_all.sum() > 50
    truth = candidates[seen_by_all][None]
    result = triangulate(project_detections(rig, truth), rig, backend=backend)
    assert result.valid.all() and (result.n_inliers == 4).all()
    assert _errors_mm(result, truth).max() < 0.1


def test_relabel_undoes_the_swaps(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 20, seed=11, noise_px=1.0, swap_fraction=0.3)
    result = triangulate(data.points2d, rig8, skeleton=MACAQUE, backend=backend)
    relabelled = result.relabel(data.points2d)
    unswapped = synthetic_detections(rig8, 20, seed=11, noise_px=1.0)
    # Wherever the labels were exchanged, relabelling gives back the true labels.
    found = result.swapped
    truly = data.swapped_views[..., None] & np.isin(np.arange(13), [3, 4, 5, 6, 8, 9, 10, 11])
    seen = np.isfinite(data.points2d[..., 0]) & np.isfinite(
        data.points2d[..., MACAQUE.swap_permutation, 0]
    )
    assert found[truly & seen].mean() > 0.9
    # A few views see the two limbs of a pair nearly on one line of sight, where either
    # labelling fits: exchanging those is harmless, and rare.
    assert found[~truly & seen].mean() < 0.03
    right = found & truly
    np.testing.assert_allclose(relabelled[right], unswapped.points2d[right], atol=1e-12)
    np.testing.assert_array_equal(relabelled[~found], data.points2d[~found])


BAD_INPUTS = [
    (
        {"points2d": np.zeros((8, 13))},
        r"^points2d must have shape \(F, V, J, 2\) or \(V, J, 2\), got \(8, 13\)$",
    ),
    (
        {"points2d": np.zeros((2, 8, 13, 3))},
        r"^points2d must have shape \(F, V, J, 2\) or \(V, J, 2\), got \(2, 8, 13, 3\)$",
    ),
    (
        {"points2d": np.zeros((2, 7, 13, 2))},
        r"^points2d has 7 views \(axis -3\), expected 8 \(the rig's cameras\)$",
    ),
    (
        {"camera_names": ["cam_1", "cam_2"]},
        r"^points2d has 8 views \(axis -3\), expected 2 \(camera_names\)$",
    ),
    (
        {"camera_names": [f"cam_{i}" for i in (1, 2, 3, 4, 5, 6, 7, 99)]},
        r"^unknown camera name\(s\) 'cam_99'; the calibration has 'cam_1', 'cam_2', 'cam_3', 'cam_4', "
        r"'cam_5', 'cam_6', 'cam_7', 'cam_8'$",
    ),
    (
        {"camera_names": [f"cam_{i}" for i in (1, 2, 3, 4, 5, 6, 7, 7)]},
        r"^camera_names repeats 'cam_7'$",
    ),
    (
        {"camera_names": "cam_1"},
        r"^camera_names must be a sequence of camera names, got the string 'cam_1'$",
    ),
    ({"threshold_mrad": -1.0}, r"^threshold_mrad must be a finite number > 0, got -1\.0$"),
    ({"threshold_mrad": 0}, r"^threshold_mrad must be a finite number > 0, got 0$"),
    ({"threshold_mrad": float("nan")}, r"^threshold_mrad must be a finite number > 0, got nan$"),
    ({"min_inliers": 1}, r"^min_inliers must be an integer >= 2, got 1$"),
    ({"min_inliers": 2.5}, r"^min_inliers must be an integer >= 2, got 2\.5$"),
    ({"mode": "ransac"}, r"^mode must be one of 'robust', 'dlt', got 'ransac'$"),
    (
        {"points2d": np.zeros((2, 8, 13, 2), dtype=complex)},
        r"^points2d must be real numbers, got dtype complex128$",
    ),
    (
        {"confidence": np.ones((2, 8, 13), dtype="m8[s]")},
        r"^confidence must be real numbers, got dtype timedelta64\[s\]$",
    ),
    (
        {"confidence": np.ones((2, 8, 12))},
        r"^confidence must have shape \(2, 8, 13\) \(points2d without its last axis\), got \(2, 8, 12\)$",
    ),
    (
        {"confidence": -np.ones((2, 8, 13))},
        r"^confidence must be >= 0 \(NaN or 0 = missing\), got -1\.0 at index \(0, 0, 0\)$",
    ),
    ({"backend": "gpu"}, r"^backend must be one of 'auto', 'numba', 'numpy', got 'gpu'$"),
    ({"max_hypotheses": 0}, r"^max_hypotheses must be an integer >= 1, got 0$"),
    ({"skeleton": "macaque"}, r"^skeleton must be a Skeleton or None, got str$"),
    (
        {"points2d": np.zeros((2, 8, 12, 2)), "skeleton": MACAQUE},
        r"^points2d has 12 landmarks \(axis -2\), but skeleton 'macaque' has 13; pass the "
        r"detector's skeleton, or skeleton=None to leave left/right labels as detected$",
    ),
]


@pytest.mark.parametrize(("overrides", "message"), BAD_INPUTS)
def test_bad_inputs_are_named(rig8: Rig, overrides: dict, message: str) -> None:
    arguments = {"points2d": np.zeros((2, 8, 13, 2)), **overrides}
    with pytest.raises(ValueError, match=message):
        triangulate(rig=rig8, **arguments)


def test_rig_must_be_a_rig() -> None:
    with pytest.raises(TypeError, match=r"^rig must be a Rig, got list$"):
        triangulate(np.zeros((2, 13, 2)), [])  # type: ignore[arg-type]
