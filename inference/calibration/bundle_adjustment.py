"""Bundle adjustment of camera poses (and lenses) and board (or point) poses.

Levenberg-Marquardt on the reduced camera system (:mod:`inference.calibration.
reduced_camera_system`): analytic Jacobians, the views eliminated block by block, a
robust (soft-L1) loss on pixel residuals; the time grows near linearly with cameras.
SciPy's ``least_squares`` (the previous solver, :mod:`inference.calibration.scipy_bundle`)
stays selectable with ``solver="scipy"`` as the benchmark's baseline and the tests'
cross-check. One camera's pose is held fixed (the gauge); the board fixes the scale.

Unknowns per camera: 6 (rvec, tvec) and, when ``refine_intrinsics``, fx fy cx cy and the
lens's distortion coefficients. Unknowns per view: 6 (board-to-world rvec, tvec), or 3
for a free point (structure from motion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from inference.calibration.projection import pack_intrinsics
from inference.calibration.reduced_camera_system import (
    ReducedCameraSystem,
    State,
    rotation_vectors,
    rotations,
)
from inference.geometry import Camera, matrix_to_rodrigues, rodrigues_to_matrix

ROBUST_LOSS = "soft_l1"
# Residuals beyond this (px) are down-weighted by the robust loss.
ROBUST_SCALE_PX = 1.0
MAX_FUNCTION_EVALUATIONS = 200
SCALE_ANCHOR_WEIGHT = 1e4  # px per metre of drift in the anchored distance
SOLVERS = ("schur", "scipy")


@dataclass(frozen=True)
class BundleResult:
    cameras: tuple[Camera, ...]
    view_rvecs: np.ndarray  # (V, 3) board-to-world (or zeros for points)
    view_tvecs: np.ndarray  # (V, 3) board origin in world (or the point)
    residuals_px: np.ndarray  # (P, 2) projected minus measured pixels, per corner
    iterations: int  # residual evaluations
    success: bool


def _distortion_slots(camera: Camera) -> int:
    return 4 if camera.fisheye else camera.distortion.size


def bundle_adjust(
    cameras: list[Camera],
    view_rvecs: np.ndarray,
    view_tvecs: np.ndarray,
    cam_index: np.ndarray,
    view_index: np.ndarray,
    local_points: np.ndarray,
    pixels: np.ndarray,
    *,
    fixed_camera: int | None = 0,
    refine_intrinsics: bool = False,
    points_only: bool = False,
    fixed_views: np.ndarray | None = None,
    fixed_cameras: np.ndarray | None = None,
    scale_anchor: tuple[int, int, float] | None = None,
    max_nfev: int = MAX_FUNCTION_EVALUATIONS,
    pixel_sigma: np.ndarray | None = None,
    solver: str = "schur",
    verbose: int = 0,
) -> BundleResult:
    """Jointly refine camera poses (and intrinsics) and view poses.

    ``cam_index``, ``view_index`` (P,) say which camera saw which view's corner
    ``local_points`` (P, 3) (board coordinates; for ``points_only`` unused zeros) at
    ``pixels`` (P, 2). Views are board-to-world (``view_rvecs``, ``view_tvecs``) or, with
    ``points_only``, free 3D points in ``view_tvecs``. ``fixed_camera`` and
    ``fixed_cameras`` (mask) hold camera poses; ``fixed_views`` (mask) holds views.
    ``scale_anchor`` (i, j, distance) holds the distance between two camera centres.
    ``max_nfev`` bounds the residual evaluations (one per step tried). ``pixel_sigma``
    (P,) is each corner's relative uncertainty: its residual is divided by it (the robust
    loss then acts on the divided residual).
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown bundle adjustment solver {solver!r}; expected one of {', '.join(SOLVERS)}")
    if solver == "scipy":
        from inference.calibration.scipy_bundle import scipy_bundle_adjust

        return scipy_bundle_adjust(
            cameras, view_rvecs, view_tvecs, cam_index, view_index, local_points, pixels,
            fixed_camera=fixed_camera, refine_intrinsics=refine_intrinsics, points_only=points_only,
            fixed_views=fixed_views, fixed_cameras=fixed_cameras, scale_anchor=scale_anchor,
            max_nfev=max_nfev, pixel_sigma=pixel_sigma, verbose=verbose,
        )
    n_cam, n_view = len(cameras), np.asarray(view_tvecs).reshape(-1, 3).shape[0]
    fixed_cam = (
        np.zeros(n_cam, bool) if fixed_cameras is None else np.asarray(fixed_cameras, bool).copy()
    )
    if fixed_camera is not None:
        fixed_cam[fixed_camera] = True
    fixed_view = np.zeros(n_view, bool) if fixed_views is None else np.asarray(fixed_views, bool)
    # Camera columns: rotation 3, translation 3, then fx fy cx cy and the distortion slots.
    slots = [_distortion_slots(c) for c in cameras]
    n_intr = 4 + max(slots, default=0) if refine_intrinsics else 0
    cam_free = np.zeros((n_cam, 6 + n_intr), bool)
    cam_free[~fixed_cam, :6] = True
    if refine_intrinsics:
        for i, s in enumerate(slots):
            cam_free[i, 6 : 10 + s] = True
    if not cam_free.any() and fixed_view.all():
        raise ValueError("bundle adjustment has nothing to adjust: every camera and view is fixed")
    view_r = np.array(view_rvecs, dtype=np.float64).reshape(n_view, 3)
    view_t = np.array(view_tvecs, dtype=np.float64).reshape(n_view, 3)
    anchor = None if scale_anchor is None else (*scale_anchor, SCALE_ANCHOR_WEIGHT)
    system = ReducedCameraSystem(
        cam_index, view_index, local_points, pixels, np.array([c.fisheye for c in cameras]),
        cam_free, ~fixed_view, points_only=points_only, loss_scale=ROBUST_SCALE_PX, anchor=anchor,
        pixel_sigma=pixel_sigma,
    )
    start = State(
        cam_r=rotations(np.stack([c.rvec for c in cameras])),
        cam_t=np.stack([c.tvec for c in cameras]).astype(np.float64),
        intr=np.stack([pack_intrinsics(c) for c in cameras]),
        view_r=np.tile(np.eye(3), (n_view, 1, 1)) if points_only else rotations(view_r),
        view_t=view_t,
    )
    # The per-corner work is vector operations: BLAS threads only contend there (3x
    # slower on two busy cores), and the reduced system is small, so one thread.
    with threadpool_limits(limits=1, user_api="blas"):
        outcome = system.solve(start, max_nfev)
    end = outcome.state
    cam_rvecs = rotation_vectors(end.cam_r)
    out = []
    for i, c in enumerate(cameras):
        if fixed_cam[i]:
            rvec, tvec = c.rvec, c.tvec
        else:
            rvec, tvec = cam_rvecs[i], end.cam_t[i]
        matrix, dist = c.matrix, c.distortion
        if refine_intrinsics:
            k = end.intr[i]
            matrix = np.array([[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])
            dist = k[4 : 4 + slots[i]].copy()
        out.append(Camera(c.name, c.size, matrix, dist, rvec, tvec, c.fisheye))
    free_views = ~fixed_view
    out_r, out_t = view_r.copy(), view_t.copy()
    out_t[free_views] = end.view_t[free_views]
    if not points_only and free_views.any():
        out_r[free_views] = rotation_vectors(end.view_r[free_views])
    if verbose:
        print(f"bundle adjustment: {outcome.evaluations} evaluations, converged: {outcome.converged}")
    return BundleResult(
        cameras=tuple(out),
        view_rvecs=out_r,
        view_tvecs=out_t,
        residuals_px=outcome.residuals_px,
        iterations=outcome.evaluations,
        success=outcome.converged,
    )


def _centre(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """Optical centre -R^T t of a world-to-camera pose."""
    return -rodrigues_to_matrix(rvec).T @ tvec


def pose_to_vectors(r: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return matrix_to_rodrigues(r), np.asarray(t, dtype=np.float64)


def vectors_to_pose(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return rodrigues_to_matrix(rvec), np.asarray(tvec, dtype=np.float64)
