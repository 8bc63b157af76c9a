"""The reference solver of bundle adjustment: SciPy's ``least_squares``.

Trust-region reflective with LSMR, the Jacobian's sparsity declared so finite differences
need only a couple of dozen residual evaluations a step, soft-L1 loss. This was the
appliance's solver until the reduced camera system
(:mod:`inference.calibration.reduced_camera_system`) replaced it: its time grows as about
the 1.6th-2nd power of the cameras (LSMR's inner iterations grow with the problem). It
stays as the baseline of the benchmark and the cross-check of the tests
(``bundle_adjust(..., solver="scipy")``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from threadpoolctl import threadpool_limits

from inference.calibration.bundle_adjustment import (
    MAX_FUNCTION_EVALUATIONS,
    ROBUST_LOSS,
    ROBUST_SCALE_PX,
    SCALE_ANCHOR_WEIGHT,
    BundleResult,
    _distortion_slots,
)
from inference.calibration.projection import pack_intrinsics, project_rows, rotate
from inference.geometry import Camera, rodrigues_to_matrix


def scipy_bundle_adjust(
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
    verbose: int = 0,
) -> BundleResult:
    """``bundle_adjust``'s problem and arguments (documented there), solved by scipy's
    ``least_squares`` on the whole sparse Jacobian: the baseline the Schur solver is
    measured against (``bundle_adjust(..., solver="scipy")``)."""
    n_cam, n_view = len(cameras), view_tvecs.shape[0]
    fixed_cam = (
        np.zeros(n_cam, bool) if fixed_cameras is None else np.asarray(fixed_cameras, bool).copy()
    )
    if fixed_camera is not None:
        fixed_cam[fixed_camera] = True
    fixed_view = np.zeros(n_view, bool) if fixed_views is None else np.asarray(fixed_views, bool)
    intr = np.stack([pack_intrinsics(c) for c in cameras])
    fisheye = np.array([c.fisheye for c in cameras])
    cam_r = np.stack([c.rvec for c in cameras])
    cam_t = np.stack([c.tvec for c in cameras])
    view_r = np.array(view_rvecs, dtype=np.float64).reshape(n_view, 3)
    view_t = np.array(view_tvecs, dtype=np.float64).reshape(n_view, 3)

    # Free-parameter layout: [camera blocks | view blocks]; each block's columns listed.
    n_intr = [4 + _distortion_slots(c) if refine_intrinsics else 0 for c in cameras]
    cam_cols: list[np.ndarray] = []
    col = 0
    for i in range(n_cam):
        width = (0 if fixed_cam[i] else 6) + n_intr[i]
        cam_cols.append(np.arange(col, col + width))
        col += width
    view_width = 3 if points_only else 6
    view_start = np.full(n_view, -1)
    free_views = np.flatnonzero(~fixed_view)
    view_start[free_views] = col + view_width * np.arange(free_views.size)
    n_params = col + view_width * free_views.size

    x0 = np.zeros(n_params)
    for i in range(n_cam):
        cols = cam_cols[i]
        k = 0
        if not fixed_cam[i]:
            x0[cols[:3]], x0[cols[3:6]] = cam_r[i], cam_t[i]
            k = 6
        if n_intr[i]:
            x0[cols[k : k + n_intr[i]]] = intr[i, : n_intr[i]]
    for v in free_views:
        s = view_start[v]
        if points_only:
            x0[s : s + 3] = view_t[v]
        else:
            x0[s : s + 3], x0[s + 3 : s + 6] = view_r[v], view_t[v]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, ...]:
        cr, ct, ki = cam_r.copy(), cam_t.copy(), intr.copy()
        for i in range(n_cam):
            cols = cam_cols[i]
            k = 0
            if not fixed_cam[i]:
                cr[i], ct[i] = x[cols[:3]], x[cols[3:6]]
                k = 6
            if n_intr[i]:
                ki[i, : n_intr[i]] = x[cols[k : k + n_intr[i]]]
        vr, vt = view_r.copy(), view_t.copy()
        if free_views.size:
            block = x[view_start[free_views][0] :].reshape(-1, view_width)
            if points_only:
                vt[free_views] = block
            else:
                vr[free_views], vt[free_views] = block[:, :3], block[:, 3:]
        return cr, ct, ki, vr, vt

    def project(x: np.ndarray) -> np.ndarray:
        cr, ct, ki, vr, vt = unpack(x)
        if points_only:
            world = vt[view_index]
        else:
            world = rotate(vr[view_index], local_points) + vt[view_index]
        return project_rows(cr[cam_index], ct[cam_index], ki[cam_index], fisheye[cam_index], world)

    inv_sigma = 1.0 if pixel_sigma is None else 1.0 / np.asarray(pixel_sigma, np.float64)[:, None]

    def residuals(x: np.ndarray) -> np.ndarray:
        r = (inv_sigma * (project(x) - pixels)).ravel()
        if scale_anchor is None:
            return r
        # Structure from motion has no board: hold the distance between two camera
        # centres, or the scale drifts along a flat valley and the solver crawls.
        cr, ct = unpack(x)[:2]
        i, j, distance = scale_anchor
        centres = [_centre(cr[k], ct[k]) for k in (i, j)]
        gap = float(np.linalg.norm(centres[0] - centres[1])) - distance
        return np.append(r, SCALE_ANCHOR_WEIGHT * gap)

    # Sparsity: each corner's two residuals depend on its camera's block and its view's.
    n_res = 2 * cam_index.size + (scale_anchor is not None)
    row_parts: list[np.ndarray] = []
    col_parts: list[np.ndarray] = []
    corner_rows = np.arange(cam_index.size)
    for i in range(n_cam):
        if cam_cols[i].size == 0:
            continue
        r_i = corner_rows[cam_index == i]
        r2 = np.concatenate([2 * r_i, 2 * r_i + 1])
        row_parts.append(np.repeat(r2, cam_cols[i].size))
        col_parts.append(np.tile(cam_cols[i], r2.size))
    has_view = view_start[view_index] >= 0
    r_v = corner_rows[has_view]
    starts = view_start[view_index[has_view]]
    for k in range(view_width):
        for parity in (0, 1):
            row_parts.append(2 * r_v + parity)
            col_parts.append(starts + k)
    if scale_anchor is not None:
        anchored = np.concatenate([cam_cols[scale_anchor[0]], cam_cols[scale_anchor[1]]])
        row_parts.append(np.full(anchored.size, n_res - 1))
        col_parts.append(anchored)
    all_rows = np.concatenate(row_parts) if row_parts else np.zeros(0, np.intp)
    all_cols = np.concatenate(col_parts) if col_parts else np.zeros(0, np.intp)
    sparsity = coo_matrix(
        (np.ones(all_rows.size, np.int8), (all_rows, all_cols)), shape=(n_res, n_params)
    )

    if n_params == 0:
        raise ValueError("bundle adjustment has nothing to adjust: every camera and view is fixed")
    # LSMR's steps are vector operations of length 2P: BLAS threads only contend there
    # (3x slower on two busy cores), so the solve runs single-threaded.
    with threadpool_limits(limits=1, user_api="blas"):
        solution = _solve(residuals, x0, sparsity, max_nfev, verbose)
    cr, ct, ki, vr, vt = unpack(solution.x)
    out = []
    for i, c in enumerate(cameras):
        matrix = np.array([[ki[i, 0], 0.0, ki[i, 2]], [0.0, ki[i, 1], ki[i, 3]], [0.0, 0.0, 1.0]])
        if not refine_intrinsics:
            matrix = c.matrix
        dist = ki[i, 4 : 4 + _distortion_slots(c)] if refine_intrinsics else c.distortion
        out.append(Camera(c.name, c.size, matrix, dist, cr[i], ct[i], c.fisheye))
    return BundleResult(
        cameras=tuple(out),
        view_rvecs=vr,
        view_tvecs=vt,
        residuals_px=(project(solution.x) - pixels),  # the anchor row is not a pixel
        iterations=int(solution.nfev),
        success=bool(solution.success),
    )


def _centre(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """Optical centre -R^T t of a world-to-camera pose."""
    return -rodrigues_to_matrix(rvec).T @ tvec


def _solve(residuals, x0: np.ndarray, sparsity, max_nfev: int, verbose: int):
    return least_squares(
        residuals,
        x0,
        jac_sparsity=sparsity.tocsr(),
        method="trf",
        tr_solver="lsmr",
        loss=ROBUST_LOSS,
        f_scale=ROBUST_SCALE_PX,
        x_scale="jac",
        max_nfev=max_nfev,
        verbose=verbose,
    )
