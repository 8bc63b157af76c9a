"""Compiled per-landmark fitting: two-view hypotheses, MSAC scoring, weighted refit.

Each function works on one landmark's row of V views (undistorted ``xs``, ``ys``,
confidence ``ws``, ``usable`` mask) and the packed camera arrays of
:mod:`inference.geometry.ransac_common`; :mod:`inference.geometry.ransac_numba` runs them
per frame. Per-view loops index the (column, view) layouts directly so that they compile
to SIMD code.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from inference.geometry.lens_numba import SIMD
from inference.geometry.numba_cache import CACHE
from inference.geometry.packed_cameras import COL_CENTER, COL_FOCAL, COL_T
from inference.geometry.ransac_common import (
    LOCAL_OPTIMISATION_ROUNDS,
    MAX_HYPOTHESIS_NORM_M,
    MIN_RAY_SIN_SQ,
    MIN_RELATIVE_DETERMINANT,
    required_hypotheses,
)

_required_hypotheses = nb.njit(cache=CACHE)(required_hypotheses)


@nb.njit(cache=CACHE, error_model="numpy")
def midpoint(
    cam: np.ndarray, a: int, xa: float, ya: float, b: int, xb: float, yb: float, out: np.ndarray
) -> bool:
    """Midpoint of the closest approach of two undistorted rays; False if degenerate."""
    # Ray direction in world: R^T [x, y, 1], i.e. x R_row0 + y R_row1 + R_row2.
    da0 = xa * cam[a, 0] + ya * cam[a, 3] + cam[a, 6]
    da1 = xa * cam[a, 1] + ya * cam[a, 4] + cam[a, 7]
    da2 = xa * cam[a, 2] + ya * cam[a, 5] + cam[a, 8]
    db0 = xb * cam[b, 0] + yb * cam[b, 3] + cam[b, 6]
    db1 = xb * cam[b, 1] + yb * cam[b, 4] + cam[b, 7]
    db2 = xb * cam[b, 2] + yb * cam[b, 5] + cam[b, 8]
    w0 = cam[a, COL_CENTER] - cam[b, COL_CENTER]
    w1 = cam[a, COL_CENTER + 1] - cam[b, COL_CENTER + 1]
    w2 = cam[a, COL_CENTER + 2] - cam[b, COL_CENTER + 2]
    aa = da0 * da0 + da1 * da1 + da2 * da2
    ab = da0 * db0 + da1 * db1 + da2 * db2
    bb = db0 * db0 + db1 * db1 + db2 * db2
    aw = da0 * w0 + da1 * w1 + da2 * w2
    bw = db0 * w0 + db1 * w1 + db2 * w2
    denom = aa * bb - ab * ab
    if not denom > MIN_RAY_SIN_SQ * aa * bb:
        return False
    s = (ab * bw - bb * aw) / denom
    t = (aa * bw - ab * aw) / denom
    if not (s > 0.0 and t > 0.0):  # the rays meet behind a camera
        return False
    out[0] = 0.5 * (cam[a, COL_CENTER] + s * da0 + cam[b, COL_CENTER] + t * db0)
    out[1] = 0.5 * (cam[a, COL_CENTER + 1] + s * da1 + cam[b, COL_CENTER + 1] + t * db1)
    out[2] = 0.5 * (cam[a, COL_CENTER + 2] + s * da2 + cam[b, COL_CENTER + 2] + t * db2)
    norm = abs(out[0]) + abs(out[1]) + abs(out[2])
    return norm < MAX_HYPOTHESIS_NORM_M


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def msac(
    scoring: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    w32: np.ndarray,
    o32: np.ndarray,
    usable: np.ndarray,
    point: np.ndarray,
    t2: np.float32,
) -> tuple[float, int]:
    """MSAC cost (float32 terms, float64 sum) and inlier count of one hypothesis.

    Residuals are normalised (undistorted image at focal length 1, i.e. radians for small
    angles); ``t2`` is the squared angular threshold. An inlier costs ``w32`` times its
    squared residual, an outlier ``o32`` times ``t2``: ``o32 = w32`` is plain MSAC, another
    outlier weight per view is step 4b of ransac_common.
    """
    q0 = np.float32(point[0])
    q1 = np.float32(point[1])
    q2 = np.float32(point[2])
    cost = 0.0
    count = 0
    for v in range(x32.shape[0]):
        p0 = scoring[0, v] * q0 + scoring[1, v] * q1 + scoring[2, v] * q2 + scoring[9, v]
        p1 = scoring[3, v] * q0 + scoring[4, v] * q1 + scoring[5, v] * q2 + scoring[10, v]
        p2 = scoring[6, v] * q0 + scoring[7, v] * q1 + scoring[8, v] * q2 + scoring[11, v]
        ex = p0 - x32[v] * p2
        ey = p1 - y32[v] * p2
        e2 = ex * ex + ey * ey
        d2 = p2 * p2
        inside = (p2 > 0) & (e2 < t2 * d2)
        term = w32[v] * (e2 / d2) if inside else o32[v] * t2
        cost += np.float64(term)
        count += np.int64(inside) * np.int64(usable[v])
    return cost, count


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def inliers(
    cols: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    usable: np.ndarray,
    point: np.ndarray,
    t2: float,
    mask: np.ndarray,
) -> int:
    """Mark views whose normalised (angular) residual at ``point`` is under the threshold.

    ``cols`` is the (N_CAMERA_COLUMNS, V) camera layout.
    """
    q0, q1, q2 = point[0], point[1], point[2]
    count = 0
    for v in range(xs.shape[0]):
        p0 = cols[0, v] * q0 + cols[1, v] * q1 + cols[2, v] * q2 + cols[COL_T, v]
        p1 = cols[3, v] * q0 + cols[4, v] * q1 + cols[5, v] * q2 + cols[COL_T + 1, v]
        p2 = cols[6, v] * q0 + cols[7, v] * q1 + cols[8, v] * q2 + cols[COL_T + 2, v]
        ex = p0 / p2 - xs[v]
        ey = p1 / p2 - ys[v]
        inside = usable[v] & (p2 > 0.0) & (ex * ex + ey * ey < t2)
        mask[v] = inside
        count += np.int64(inside)
    return count


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def solve_normal_equations(
    m00: float, m01: float, m02: float, m11: float, m12: float, m22: float,
    b0: float, b1: float, b2: float, point: np.ndarray,
) -> bool:
    """Solve the symmetric 3x3 system M point = b (upper triangle of M given) by its
    adjugate; leaves ``point`` alone and returns False when M is (nearly) singular."""
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    mean_eigenvalue = (m00 + m11 + m22) / 3.0
    if not det > MIN_RELATIVE_DETERMINANT * mean_eigenvalue**3:
        return False
    point[0] = (i00 * b0 + i01 * b1 + i02 * b2) / det
    point[1] = (i01 * b0 + i11 * b1 + i12 * b2) / det
    point[2] = (i02 * b0 + i12 * b1 + i22 * b2) / det
    return True


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def inliers_and_refit(
    cols: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    point: np.ndarray,
    t2: float,
    mask: np.ndarray,
) -> int:
    """Inliers at ``point``, then the weighted linear least-squares fit on them, in one pass.

    Each inlier view gives x (r3 . X + t3) - (r1 . X + t1) = 0 and the same for y; rows
    are weighted by confidence * (focal / depth)^2 at the current point, which makes the
    algebraic residual the reprojection error in pixels. Updates ``point`` in place and
    returns the inlier count, 0 when under 2 or the rays are (nearly) parallel.
    """
    q0, q1, q2 = point[0], point[1], point[2]
    count = 0
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    b0 = b1 = b2 = 0.0
    for v in range(xs.shape[0]):
        p0 = cols[0, v] * q0 + cols[1, v] * q1 + cols[2, v] * q2 + cols[COL_T, v]
        p1 = cols[3, v] * q0 + cols[4, v] * q1 + cols[5, v] * q2 + cols[COL_T + 1, v]
        p2 = cols[6, v] * q0 + cols[7, v] * q1 + cols[8, v] * q2 + cols[COL_T + 2, v]
        x = xs[v]
        y = ys[v]
        ex = p0 / p2 - x
        ey = p1 / p2 - y
        focal_sq = cols[COL_FOCAL, v] * cols[COL_FOCAL, v]
        inside = usable[v] & (p2 > 0.0) & (ex * ex + ey * ey < t2)
        mask[v] = inside
        count += np.int64(inside)
        g = ws[v] * focal_sq / (p2 * p2) if inside else 0.0
        a0 = x * cols[6, v] - cols[0, v]
        a1 = x * cols[7, v] - cols[1, v]
        a2 = x * cols[8, v] - cols[2, v]
        ba = cols[COL_T, v] - x * cols[COL_T + 2, v]
        c0 = y * cols[6, v] - cols[3, v]
        c1 = y * cols[7, v] - cols[4, v]
        c2 = y * cols[8, v] - cols[5, v]
        bc = cols[COL_T + 1, v] - y * cols[COL_T + 2, v]
        m00 += g * (a0 * a0 + c0 * c0)
        m01 += g * (a0 * a1 + c0 * c1)
        m02 += g * (a0 * a2 + c0 * c2)
        m11 += g * (a1 * a1 + c1 * c1)
        m12 += g * (a1 * a2 + c1 * c2)
        m22 += g * (a2 * a2 + c2 * c2)
        b0 += g * (a0 * ba + c0 * bc)
        b1 += g * (a1 * ba + c1 * bc)
        b2 += g * (a2 * ba + c2 * bc)
    if count < 2:
        return 0
    if not solve_normal_equations(m00, m01, m02, m11, m12, m22, b0, b1, b2, point):
        return 0
    return count


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def refit_masked(
    cols: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    mask: np.ndarray,
    point: np.ndarray,
    depth_weighted: bool,
) -> bool:
    """The weighted linear least-squares fit of ``inliers_and_refit`` on a given mask.

    ``depth_weighted`` False weighs rows by confidence * focal^2 alone (every depth taken
    as 1), the start of the plain DLT that has no point yet. Updates ``point`` in place;
    False when the rays are (nearly) parallel.
    """
    q0, q1, q2 = point[0], point[1], point[2]
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    b0 = b1 = b2 = 0.0
    for v in range(xs.shape[0]):
        p2 = cols[6, v] * q0 + cols[7, v] * q1 + cols[8, v] * q2 + cols[COL_T + 2, v]
        x = xs[v]
        y = ys[v]
        focal_sq = cols[COL_FOCAL, v] * cols[COL_FOCAL, v]
        depth_sq = p2 * p2 if depth_weighted else 1.0
        g = ws[v] * focal_sq / depth_sq if mask[v] else 0.0
        a0 = x * cols[6, v] - cols[0, v]
        a1 = x * cols[7, v] - cols[1, v]
        a2 = x * cols[8, v] - cols[2, v]
        ba = cols[COL_T, v] - x * cols[COL_T + 2, v]
        c0 = y * cols[6, v] - cols[3, v]
        c1 = y * cols[7, v] - cols[4, v]
        c2 = y * cols[8, v] - cols[5, v]
        bc = cols[COL_T + 1, v] - y * cols[COL_T + 2, v]
        m00 += g * (a0 * a0 + c0 * c0)
        m01 += g * (a0 * a1 + c0 * c1)
        m02 += g * (a0 * a2 + c0 * c2)
        m11 += g * (a1 * a1 + c1 * c1)
        m12 += g * (a1 * a2 + c1 * c2)
        m22 += g * (a2 * a2 + c2 * c2)
        b0 += g * (a0 * ba + c0 * bc)
        b1 += g * (a1 * ba + c1 * bc)
        b2 += g * (a2 * ba + c2 * bc)
    return solve_normal_equations(m00, m01, m02, m11, m12, m22, b0, b1, b2, point)


@nb.njit(cache=CACHE, error_model="numpy")
def fit_all_views(
    cols: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    point: np.ndarray,
    mask: np.ndarray,
) -> int:
    """Plain confidence-weighted DLT on every usable view (``mode="dlt"``).

    One fit with unit depths, then LOCAL_OPTIMISATION_ROUNDS refits weighted at the
    current point's depths. Returns the number of views used, 0 when under 2 or degenerate.
    """
    count = 0
    for v in range(usable.shape[0]):
        mask[v] = usable[v]
        count += np.int64(usable[v])
    if count < 2:
        return 0
    if not refit_masked(cols, xs, ys, ws, mask, point, False):
        return 0
    for _ in range(LOCAL_OPTIMISATION_ROUNDS):
        if not refit_masked(cols, xs, ys, ws, mask, point, True):
            return 0
    return count


@nb.njit(cache=CACHE, error_model="numpy")
def local_optimise(
    cols: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    point: np.ndarray,
    t2: float,
    mask: np.ndarray,
    required: int,
) -> int:
    """(Inliers -> refit) LOCAL_OPTIMISATION_ROUNDS times, then the final inlier count.

    Returns 0 (failed) when the final count is under ``required`` (>= 2).
    """
    for _ in range(LOCAL_OPTIMISATION_ROUNDS):
        if inliers_and_refit(cols, xs, ys, ws, usable, point, t2, mask) == 0:
            return 0
    count = inliers(cols, xs, ys, usable, point, t2, mask)
    return count if count >= required else 0


@nb.njit(cache=CACHE, error_model="numpy")
def ransac(
    cam: np.ndarray,
    scoring: np.ndarray,
    pairs: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    w32: np.ndarray,
    o32: np.ndarray,
    penalised: bool,
    usable: np.ndarray,
    t2: float,
    max_hypotheses: int,
    best: np.ndarray,
    scratch: np.ndarray,
) -> bool:
    """Best two-view hypothesis into ``best``; False when there is none.

    Hypotheses are ranked by their number of inlier views first and by MSAC cost among
    equal counts, so a consensus of many views with ordinary residuals beats a pair that
    only fits itself. With ``penalised``, ``o32`` weighs each view's outlier term; else
    each view's own ``w32`` does (plain MSAC; ``o32`` unused).
    """
    n_valid = 0
    for v in range(usable.shape[0]):
        if usable[v]:
            n_valid += 1
    if n_valid < 2:
        return False
    t2f = np.float32(t2)
    best_cost = math.inf
    best_count = -1
    found = False
    budget = max_hypotheses
    drawn = 0
    for p in range(pairs.shape[0]):
        if drawn >= budget:
            break
        a = pairs[p, 0]
        b = pairs[p, 1]
        if not (usable[a] and usable[b]):
            continue
        drawn += 1
        if not midpoint(cam, a, xs[a], ys[a], b, xs[b], ys[b], scratch):
            continue
        cost, count = msac(scoring, x32, y32, w32, o32 if penalised else w32, usable, scratch, t2f)
        if count > best_count or (count == best_count and cost < best_cost):
            best_cost = cost
            best_count = count
            best[:] = scratch
            found = True
            budget = _required_hypotheses(count, n_valid, max_hypotheses)
    return found
