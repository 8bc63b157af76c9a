"""The compiled triangulation kernel: undistortion, RANSAC, swaps and refit in one pass.

One serial numba function (``cache=CACHE``, no ``prange``) handles a batch of frames; the
algorithm is the one described in :mod:`inference.geometry.ransac_common`, step for step
as :mod:`inference.geometry.ransac_numpy` does it, so both give the same result. Keeping
everything in one call matters for the live case: a single frame costs one dispatch.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from inference.geometry.fit_numba import fit_all_views, local_optimise, ransac
from inference.geometry.lens_numba import SIMD, pixel_error_sum, undistort_row
from inference.geometry.numba_cache import CACHE
from inference.geometry.packed_cameras import (
    COL_DIST,
    COL_FISHEYE,
    COL_HEIGHT,
    COL_T,
    COL_WIDTH,
)
from inference.geometry.ransac_common import (
    FRAME_EVIDENCE_MIN_INLIERS,
    IMAGE_MARGIN_FRACTION,
    SUSPECT_MIN_REJECTIONS,
    TRUSTED_VIEW_PENALTY,
)


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def _truncated_residuals(
    cols: np.ndarray,
    point: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    usable: np.ndarray,
    t2: float,
    out: np.ndarray,
) -> None:
    """(V,) squared normalised residuals of ``point``, truncated at ``t2`` (swaps.py)."""
    q0, q1, q2 = point[0], point[1], point[2]
    for v in range(xs.shape[0]):
        p0 = cols[0, v] * q0 + cols[1, v] * q1 + cols[2, v] * q2 + cols[COL_T, v]
        p1 = cols[3, v] * q0 + cols[4, v] * q1 + cols[5, v] * q2 + cols[COL_T + 1, v]
        p2 = cols[6, v] * q0 + cols[7, v] * q1 + cols[8, v] * q2 + cols[COL_T + 2, v]
        ex = p0 / p2 - xs[v]
        ey = p1 / p2 - ys[v]
        squared = ex * ex + ey * ey
        out[v] = min(squared, t2) if usable[v] and p2 > 0.0 else t2


@nb.njit(cache=CACHE, error_model="numpy")
def _exchange(a: np.ndarray, v: int, j: int, k: int) -> None:
    held = a[j, v]
    a[j, v] = a[k, v]
    a[k, v] = held


@nb.njit(cache=CACHE, error_model="numpy")
def triangulate_frames(
    points2d: np.ndarray,
    confidence: np.ndarray,
    has_confidence: bool,
    cam: np.ndarray,
    cols: np.ndarray,
    scoring: np.ndarray,
    pairs: np.ndarray,
    threshold_rad: float,
    max_hypotheses: int,
    min_inliers: int,
    all_views: bool,
    swap_pairs: np.ndarray,
    out_points: np.ndarray,
    out_inliers: np.ndarray,
    out_n_inliers: np.ndarray,
    out_n_present: np.ndarray,
    out_error_inliers: np.ndarray,
    out_error_present: np.ndarray,
    out_swapped: np.ndarray,
) -> None:
    """Triangulate (F, V, J, 2) distorted pixels into the preallocated outputs.

    ``out_points`` (F, J, 3) float64, ``out_inliers`` and ``out_swapped`` (F, V, J) bool,
    ``out_n_inliers`` and ``out_n_present`` (F, J) int64, ``out_error_inliers`` and
    ``out_error_present`` (F, J) float64. ``threshold_rad`` is the angular inlier
    threshold; a robust fit needs min(``min_inliers``, views present) inliers (at least
    2); ``all_views`` fits every present view instead (plain weighted DLT).
    ``swap_pairs`` (S, 2) lists the (right, left) landmarks to resolve (S = 0: none).
    """
    n_frames, n_views, n_joints = points2d.shape[0], points2d.shape[1], points2d.shape[2]
    t2 = threshold_rad * threshold_rad
    xs = np.zeros((n_joints, n_views))
    ys = np.zeros((n_joints, n_views))
    ws = np.zeros((n_joints, n_views))
    x32 = np.zeros((n_joints, n_views), dtype=np.float32)
    y32 = np.zeros((n_joints, n_views), dtype=np.float32)
    w32 = np.zeros((n_joints, n_views), dtype=np.float32)
    usable = np.zeros((n_joints, n_views), dtype=np.bool_)
    source = np.zeros((n_joints, n_views), dtype=np.int64)  # input landmark used (swaps)
    fitted = np.zeros((n_joints, 3))
    masks = np.zeros((n_joints, n_views), dtype=np.bool_)
    counts = np.zeros(n_joints, dtype=np.int64)
    required = np.zeros(n_joints, dtype=np.int64)
    scratch = np.zeros(3)
    trial = np.zeros(3)
    trial_mask = np.zeros(n_views, dtype=np.bool_)
    o32 = np.zeros(n_views, dtype=np.float32)
    rejected = np.zeros(n_views, dtype=np.int64)
    candidate = np.zeros(n_joints, dtype=np.bool_)
    pair_costs = np.zeros((4, n_views))
    radial_only = np.zeros(n_views, dtype=np.bool_)
    low_u = np.empty(n_views)
    high_u = np.empty(n_views)
    low_v = np.empty(n_views)
    high_v = np.empty(n_views)
    for v in range(n_views):
        radial_only[v] = (
            cam[v, COL_FISHEYE] == 0.0
            and cam[v, COL_DIST + 2] == 0.0
            and cam[v, COL_DIST + 3] == 0.0
        )
        low_u[v] = -IMAGE_MARGIN_FRACTION * cam[v, COL_WIDTH]
        high_u[v] = (1.0 + IMAGE_MARGIN_FRACTION) * cam[v, COL_WIDTH]
        low_v[v] = -IMAGE_MARGIN_FRACTION * cam[v, COL_HEIGHT]
        high_v[v] = (1.0 + IMAGE_MARGIN_FRACTION) * cam[v, COL_HEIGHT]
    all_radial = bool(radial_only.all())
    u_row = np.zeros(n_views)
    v_row = np.zeros(n_views)
    row_scratch = np.zeros((3, n_views))
    for n in range(n_frames):
        for j in range(n_joints):
            for v in range(n_views):
                u = points2d[n, v, j, 0]
                w = points2d[n, v, j, 1]
                inside = low_u[v] <= u <= high_u[v] and low_v[v] <= w <= high_v[v]
                u_row[v] = u if inside else math.nan
                v_row[v] = w if inside else math.nan
            undistort_row(cols, cam, radial_only, u_row, v_row, xs[j], ys[j], row_scratch)
            for v in range(n_views):
                x = xs[j, v]
                y = ys[j, v]
                c = confidence[n, v, j] if has_confidence else 1.0
                ok = math.isfinite(x) and math.isfinite(y) and c > 0.0
                if not ok:
                    x = y = c = 0.0
                xs[j, v] = x
                ys[j, v] = y
                ws[j, v] = c
                x32[j, v] = x
                y32[j, v] = y
                w32[j, v] = c
                usable[j, v] = ok
                source[j, v] = j
        for j in range(n_joints):
            counts[j] = 0
            present = 0
            for v in range(n_views):
                present += np.int64(usable[j, v])
            required[j] = max(2, min(min_inliers, present))
            if all_views:
                counts[j] = fit_all_views(cols, xs[j], ys[j], ws[j], usable[j], fitted[j], masks[j])
            elif ransac(
                cam,
                scoring,
                pairs,
                xs[j],
                ys[j],
                x32[j],
                y32[j],
                w32[j],
                w32[j],
                False,
                usable[j],
                t2,
                max_hypotheses,
                fitted[j],
                scratch,
            ):
                counts[j] = local_optimise(
                    cols, xs[j], ys[j], ws[j], usable[j], fitted[j], t2, masks[j], required[j]
                )
        # Step 4b: the two-view fits of landmarks that more views saw, ranked again with
        # the frame's evidence about each view (counted only where there is such a fit).
        n_candidates = 0
        for j in range(n_joints):
            candidate[j] = False
            if counts[j] == 2 and not all_views:
                present = 0
                for v in range(n_views):
                    present += np.int64(usable[j, v])
                candidate[j] = present >= 3
                n_candidates += np.int64(candidate[j])
        if n_candidates > 0:
            rejected[:] = 0
            for j in range(n_joints):
                if counts[j] >= FRAME_EVIDENCE_MIN_INLIERS:
                    for v in range(n_views):
                        rejected[v] += np.int64(usable[j, v] and not masks[j, v])
            for j in range(n_joints):
                if not candidate[j]:
                    continue
                for v in range(n_views):
                    trusted = usable[j, v] and rejected[v] < SUSPECT_MIN_REJECTIONS
                    o32[v] = w32[j, v] + np.float32(TRUSTED_VIEW_PENALTY if trusted else 0.0)
                if ransac(
                    cam, scoring, pairs, xs[j], ys[j], x32[j], y32[j], w32[j], o32, True, usable[j],
                    t2, max_hypotheses, trial, scratch,
                ):  # fmt: skip
                    count = local_optimise(
                        cols, xs[j], ys[j], ws[j], usable[j], trial, t2, trial_mask, required[j]
                    )
                    if count > 0:
                        counts[j] = count
                        fitted[j, :] = trial
                        masks[j, :] = trial_mask
        for s in range(swap_pairs.shape[0]):
            r = swap_pairs[s, 0]
            left = swap_pairs[s, 1]
            if counts[r] == 0 or counts[left] == 0:
                continue
            # Truncated residuals of both points against both labellings, every view.
            _truncated_residuals(cols, fitted[r], xs[r], ys[r], usable[r], t2, pair_costs[0])
            _truncated_residuals(
                cols, fitted[left], xs[left], ys[left], usable[left], t2, pair_costs[1]
            )
            _truncated_residuals(
                cols, fitted[r], xs[left], ys[left], usable[left], t2, pair_costs[2]
            )
            _truncated_residuals(cols, fitted[left], xs[r], ys[r], usable[r], t2, pair_costs[3])
            any_swap = False
            for v in range(n_views):
                if pair_costs[2, v] + pair_costs[3, v] < pair_costs[0, v] + pair_costs[1, v]:
                    any_swap = True
                    for a in (xs, ys, ws):
                        _exchange(a, v, r, left)
                    _exchange(usable, v, r, left)
                    _exchange(source, v, r, left)
                    out_swapped[n, v, r] = True
                    out_swapped[n, v, left] = True
            if any_swap:
                for j in (r, left):
                    present = 0
                    for v in range(n_views):
                        present += np.int64(usable[j, v])
                    required[j] = max(2, min(min_inliers, present))
                    if all_views:
                        counts[j] = fit_all_views(
                            cols, xs[j], ys[j], ws[j], usable[j], fitted[j], masks[j]
                        )
                    else:
                        counts[j] = local_optimise(
                            cols, xs[j], ys[j], ws[j], usable[j], fitted[j], t2, masks[j], required[j]
                        )
        for j in range(n_joints):
            out_n_inliers[n, j] = counts[j]
            present = 0
            for v in range(n_views):
                present += np.int64(usable[j, v])
            out_n_present[n, j] = present
            if counts[j] == 0:
                out_points[n, j, :] = math.nan
                out_error_inliers[n, j] = math.nan
                out_error_present[n, j] = math.nan
                for v in range(n_views):
                    out_inliers[n, v, j] = False
                continue
            out_points[n, j, :] = fitted[j]
            for v in range(n_views):
                out_inliers[n, v, j] = masks[j, v]
                k = source[j, v]
                u_row[v] = points2d[n, v, k, 0] if usable[j, v] else 0.0
                v_row[v] = points2d[n, v, k, 1] if usable[j, v] else 0.0
            total = pixel_error_sum(
                cols, cam, radial_only, all_radial, fitted[j], masks[j], u_row, v_row
            )
            out_error_inliers[n, j] = total / counts[j]
            total = pixel_error_sum(
                cols, cam, radial_only, all_radial, fitted[j], usable[j], u_row, v_row
            )
            out_error_present[n, j] = total / present
