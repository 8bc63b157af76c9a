"""Bundle adjustment on the reduced camera system: its Jacobian, and agreement with SciPy's solver."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_helpers import STUDIO_BOARD, projected_observations, small_rig

from inference.calibration import parse_board
from inference.calibration.bundle_adjustment import bundle_adjust, pose_to_vectors
from inference.calibration.camera_graph import rotation_angle_deg
from inference.calibration.projection import project_camera_points, projection_jacobian
from inference.calibration.synthetic import perturb_camera
from inference.geometry import Camera


@pytest.mark.parametrize("fisheye", [False, True])
def test_the_projection_jacobian_is_the_derivative(fisheye: bool) -> None:
    rng = np.random.default_rng(3)
    m = 40
    points = np.column_stack([rng.uniform(-0.8, 0.8, (m, 2)), rng.uniform(0.5, 3.0, m)])
    points[0] = [0.0, 0.0, 1.0]  # on the axis, where the fisheye's r is 0
    points[1] = [0.1, 0.2, -1.0]  # behind the camera
    lens = [0.05, -0.01, 0.003, -0.001, 0.0] if fisheye else [0.1, -0.05, 0.001, -0.002, 0.01]
    intrinsics = np.tile([800.0, 790.0, 640.0, 512.0, *lens], (m, 1))
    flags = np.full(m, fisheye)
    pixels, d_point, d_intr = projection_jacobian(points, intrinsics, flags)
    assert np.allclose(pixels, project_camera_points(points, intrinsics, flags))
    front = np.arange(m) != 1  # the stand-in pixel behind the camera has no derivative
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        numeric = (
            project_camera_points(points + e, intrinsics, flags)
            - project_camera_points(points - e, intrinsics, flags)
        ) / (2 * h)
        assert np.allclose(d_point[front, :, k], numeric[front], atol=1e-5), k
    for k in range(9):
        e = np.zeros(9)
        e[k] = h
        numeric = (
            project_camera_points(points, intrinsics + e, flags)
            - project_camera_points(points, intrinsics - e, flags)
        ) / (2 * h)
        assert np.allclose(d_intr[front, :, k], numeric[front], atol=1e-5), k
    assert not d_point[1].any() and not d_intr[1].any()


def _board_problem(
    n_cameras: int, n_poses: int, seed: int, *, outliers: float = 0.0, lens_error: float = 0.0
):
    """(truth, start cameras, board rvecs, tvecs, flat observations) of a small rig whose
    poses start off by a few mm and a few 1/10 degree, the focal lengths by ``lens_error``
    (relative) and the principal points by ``lens_error`` * 300 px."""
    rng = np.random.default_rng(seed)
    rig = list(small_rig(n_cameras))
    board = parse_board(STUDIO_BOARD)
    observations, poses = projected_observations(rig, STUDIO_BOARD, n_poses, seed=seed)
    ci, vi, local, px = observations.flat(board)
    bad = rng.random(ci.size) < outliers
    px = px.copy()
    px[bad] += rng.normal(0.0, 20.0, (int(bad.sum()), 2))
    start = [rig[0]]
    for c in rig[1:]:
        moved = perturb_camera(c, shift_m=rng.normal(0, 0.005, 3), turn_rvec=rng.normal(0, 0.003, 3))
        k = moved.matrix.copy()
        k[0, 0] *= 1.0 + lens_error
        k[:2, 2] += rng.normal(0, 300.0 * lens_error, 2)
        start.append(Camera(c.name, c.size, k, moved.distortion, moved.rvec, moved.tvec, c.fisheye))
    rvecs = np.array([pose_to_vectors(r, t)[0] for r, t in poses])
    tvecs = np.array([t + rng.normal(0, 0.003, 3) for _, t in poses])
    return rig, start, rvecs, tvecs, (ci, vi, local, px)


def _largest_difference(a: list[Camera], b: list[Camera]) -> tuple[float, float, float]:
    centre = max(float(np.linalg.norm(x.center - y.center)) for x, y in zip(a, b, strict=True))
    turn = max(float(rotation_angle_deg(x.rotation @ y.rotation.T)) for x, y in zip(a, b, strict=True))
    lens = max(float(np.max(np.abs(x.matrix - y.matrix))) for x, y in zip(a, b, strict=True))
    return centre * 1000.0, turn, lens


def _robust_cost(residuals: np.ndarray) -> float:
    return float(np.sum(2.0 * (np.sqrt(1.0 + residuals**2) - 1.0)))  # soft-L1 at 1 px


@pytest.mark.parametrize("outliers", [0.0, 0.03])
def test_the_reduced_camera_system_finds_scipys_minimum(outliers: float) -> None:
    truth, start, rvecs, tvecs, flat = _board_problem(6, 30, seed=7, outliers=outliers)
    runs = {solver: bundle_adjust(start, rvecs, tvecs, *flat, solver=solver) for solver in ("schur", "scipy")}
    schur, scipy = runs["schur"], runs["scipy"]
    assert schur.success and scipy.success
    assert _robust_cost(schur.residuals_px) <= _robust_cost(scipy.residuals_px) * (1 + 1e-9)
    # SciPy stops at a relative cost change of 1e-8 (0.1 mm short with the outliers);
    # started from the reduced system's answer it finds nothing left to improve.
    again = bundle_adjust(list(schur.cameras), schur.view_rvecs, schur.view_tvecs, *flat, solver="scipy")
    centre_mm, turn_deg, _ = _largest_difference(list(again.cameras), list(schur.cameras))
    assert centre_mm < 1e-3 and turn_deg < 1e-4
    assert np.allclose(again.view_tvecs, schur.view_tvecs, atol=1e-6)
    centre_mm, turn_deg, _ = _largest_difference(list(schur.cameras), list(scipy.cameras))
    assert centre_mm < 0.2 and turn_deg < 0.005
    # And at the truth: the robust loss keeps the 3 % of 20 px outliers from pulling.
    centre_mm, turn_deg, _ = _largest_difference(list(schur.cameras), truth)
    assert centre_mm < 2.0 and turn_deg < 0.05
    inliers = np.linalg.norm(schur.residuals_px, axis=1) < 3.0
    assert np.sqrt(np.mean(np.sum(schur.residuals_px[inliers] ** 2, axis=1))) < 0.5


def test_refined_lenses_reach_at_least_scipys_minimum() -> None:
    truth, start, rvecs, tvecs, flat = _board_problem(6, 30, seed=8, lens_error=0.003)
    assert _largest_difference(start, truth)[2] > 1.0  # the lenses start off
    runs = {
        solver: bundle_adjust(start, rvecs, tvecs, *flat, refine_intrinsics=True, solver=solver, max_nfev=60)
        for solver in ("schur", "scipy")
    }
    schur, scipy = runs["schur"], runs["scipy"]
    # SciPy's LSMR crawls along the focal/distance valley; the direct solve converges.
    assert schur.success
    assert _robust_cost(schur.residuals_px) <= _robust_cost(scipy.residuals_px) * (1 + 1e-9)
    centre_mm, turn_deg, lens_px = _largest_difference(list(schur.cameras), list(scipy.cameras))
    assert centre_mm < 3.0 and turn_deg < 0.05 and lens_px < 3.0
    # (Six cameras and 30 views pin free lenses only to ~1 cm: that is the data, not the solver.)
    assert [c.distortion.size for c in schur.cameras] == [c.distortion.size for c in truth]


def test_free_points_with_a_scale_anchor_and_sigmas_match_scipy() -> None:
    rng = np.random.default_rng(11)
    rig = list(small_rig(5))
    points = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.2], (150, 3))
    rows = []
    for c, cam in enumerate(rig):
        uv = cam.project(points)
        seen = np.flatnonzero(np.all(np.isfinite(uv), axis=1) & np.all((uv >= 0) & (uv < cam.size), axis=1))
        rows += [(c, p, uv[p] + rng.normal(0, 0.5, 2)) for p in seen]
    ci = np.array([r[0] for r in rows])
    pi = np.array([r[1] for r in rows])
    px = np.array([r[2] for r in rows])
    start = [rig[0]] + [
        perturb_camera(c, shift_m=rng.normal(0, 0.01, 3), turn_rvec=rng.normal(0, 0.005, 3)) for c in rig[1:]
    ]
    xyz = points + rng.normal(0, 0.01, points.shape)
    anchor = (0, 1, float(np.linalg.norm(rig[0].center - rig[1].center)))
    sigma = rng.uniform(1.0, 3.0, ci.size)  # as SfM weighs keypoints by their size
    runs = {
        solver: bundle_adjust(
            start, np.zeros_like(xyz), xyz, ci, pi, np.zeros((ci.size, 3)), px,
            points_only=True, scale_anchor=anchor, pixel_sigma=sigma, solver=solver,
        )
        for solver in ("schur", "scipy")
    }
    schur, scipy = runs["schur"], runs["scipy"]
    centre_mm, turn_deg, _ = _largest_difference(list(schur.cameras), list(scipy.cameras))
    assert centre_mm < 0.05 and turn_deg < 0.002
    assert np.allclose(schur.view_tvecs, scipy.view_tvecs, atol=5e-5)
    held = np.linalg.norm(schur.cameras[0].center - schur.cameras[1].center)
    assert held == pytest.approx(anchor[2], abs=1e-6)
    assert not schur.view_rvecs.any()


def test_fixed_cameras_and_views_stay_exactly_where_they_were() -> None:
    _, start, rvecs, tvecs, flat = _board_problem(4, 10, seed=5)
    fixed_views = np.zeros(len(tvecs), bool)
    fixed_views[:3] = True
    result = bundle_adjust(
        start, rvecs, tvecs, *flat, fixed_camera=None,
        fixed_cameras=np.array([True, False, True, False]), fixed_views=fixed_views,
    )
    for k in (0, 2):
        assert np.array_equal(result.cameras[k].rvec, start[k].rvec)
        assert np.array_equal(result.cameras[k].tvec, start[k].tvec)
    assert np.array_equal(result.view_rvecs[:3], rvecs[:3])
    assert np.array_equal(result.view_tvecs[:3], tvecs[:3])
    assert not np.allclose(result.cameras[1].tvec, start[1].tvec)


def test_bundle_adjustment_refuses_nothing_to_do_and_unknown_solvers() -> None:
    _, start, rvecs, tvecs, flat = _board_problem(3, 6, seed=2)
    with pytest.raises(ValueError, match=r"^bundle adjustment has nothing to adjust: every camera and view is fixed$"):
        bundle_adjust(
            start, rvecs, tvecs, *flat, fixed_camera=None,
            fixed_cameras=np.ones(3, bool), fixed_views=np.ones(len(tvecs), bool),
        )
    with pytest.raises(ValueError, match=r"^unknown bundle adjustment solver 'ceres'; expected one of schur, scipy$"):
        bundle_adjust(start, rvecs, tvecs, *flat, solver="ceres")
