"""The pure-NumPy triangulation path: the numba kernel's algorithm, vectorised over problems.

A *problem* is one (frame, landmark): ``V`` undistorted detections to fit one point to.
Every step of :mod:`inference.geometry.ransac_numba` is done here for all problems at
once (the adaptive RANSAC loop runs slot by slot over the problems still drawing), in the
same arithmetic, so the two backends agree to rounding. Slower, but needs only NumPy.
"""

from __future__ import annotations

import math

import numpy as np

from inference.geometry.lens_numpy import project, to_camera, undistort
from inference.geometry.packed_cameras import COL_CENTER, COL_FOCAL, COL_HEIGHT, COL_T, COL_WIDTH
from inference.geometry.ransac_common import (
    FRAME_EVIDENCE_MIN_INLIERS,
    IMAGE_MARGIN_FRACTION,
    LOCAL_OPTIMISATION_ROUNDS,
    MAX_HYPOTHESIS_NORM_M,
    MIN_HYPOTHESES,
    MIN_RAY_SIN_SQ,
    MIN_RELATIVE_DETERMINANT,
    SUCCESS_PROBABILITY,
    SUSPECT_MIN_REJECTIONS,
    TRUSTED_VIEW_PENALTY,
    RigArrays,
)
from inference.geometry.swaps import choose_swaps

# Problems handled per chunk, to bound the (problems, views) temporaries.
CHUNK_PROBLEMS = 8192


def _first_valid_pairs(
    usable: np.ndarray, pairs: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(M, k) indices into ``pairs`` of each row's first k pairs with both views usable."""
    n_rows = usable.shape[0]
    chosen = np.zeros((n_rows, k), dtype=np.int64)
    filled = np.zeros((n_rows, k), dtype=bool)
    # Most rows find their k pairs early in the list: scan a short prefix first.
    prefix = min(pairs.shape[0], 4 * k)
    todo = np.arange(n_rows) if pairs.shape[0] else np.arange(0)  # one camera: no pairs
    for length in (prefix, pairs.shape[0]):
        if todo.size == 0:
            break
        sub = usable[todo][:, pairs[:length, 0]] & usable[todo][:, pairs[:length, 1]]
        rank = np.cumsum(sub, axis=1)
        take = sub & (rank <= k)
        rows, cols = np.nonzero(take)
        slots = rank[rows, cols] - 1
        chosen[todo[rows], slots] = cols
        filled[todo[rows], slots] = True
        todo = todo[(rank[:, -1] < k) if length < pairs.shape[0] else np.zeros(todo.size, bool)]
    return chosen, filled


def _required_hypotheses(
    counts: np.ndarray, n_valid: np.ndarray, max_hypotheses: int
) -> np.ndarray:
    """Vectorised :func:`ransac_common.required_hypotheses`."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = counts / np.maximum(n_valid, 1)
        good_pair = ratio * ratio
        needed = np.ceil(math.log(1.0 - SUCCESS_PROBABILITY) / np.log(1.0 - good_pair))
    needed = np.clip(
        np.nan_to_num(needed, nan=max_hypotheses, posinf=max_hypotheses),
        MIN_HYPOTHESES,
        max_hypotheses,
    )
    out = np.where(
        good_pair >= 1.0, MIN_HYPOTHESES, np.where(good_pair <= 0.0, max_hypotheses, needed)
    )
    return out.astype(np.int64)


def _midpoints(
    cam: np.ndarray,
    a: np.ndarray,
    xa: np.ndarray,
    ya: np.ndarray,
    b: np.ndarray,
    xb: np.ndarray,
    yb: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``fit_numba.midpoint``: (R, 3) points and (R,) ok."""
    ca, cb = cam[a], cam[b]
    da = xa[:, None] * ca[:, 0:3] + ya[:, None] * ca[:, 3:6] + ca[:, 6:9]
    db = xb[:, None] * cb[:, 0:3] + yb[:, None] * cb[:, 3:6] + cb[:, 6:9]
    centre_a, centre_b = ca[:, COL_CENTER : COL_CENTER + 3], cb[:, COL_CENTER : COL_CENTER + 3]
    w = centre_a - centre_b
    aa, ab, bb = (da * da).sum(1), (da * db).sum(1), (db * db).sum(1)
    aw, bw = (da * w).sum(1), (db * w).sum(1)
    denom = aa * bb - ab * ab
    ok = denom > MIN_RAY_SIN_SQ * aa * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ab * bw - bb * aw) / denom
        t = (aa * bw - ab * aw) / denom
    ok &= (s > 0.0) & (t > 0.0)
    points = 0.5 * (centre_a + s[:, None] * da + centre_b + t[:, None] * db)
    ok &= np.abs(points).sum(1) < MAX_HYPOTHESIS_NORM_M
    return points, ok


def _msac(
    scoring: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    w32: np.ndarray,
    usable: np.ndarray,
    points: np.ndarray,
    t2: np.float32,
    outlier_w32: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``fit_numba.msac`` over R hypotheses: (R,) cost and (R,) inlier count.

    ``outlier_w32`` (R, V) weighs each view's truncated term when it is an outlier
    (default ``w32``, the confidence: plain MSAC)."""
    q = points.astype(np.float32)
    q0, q1, q2 = q[:, 0:1], q[:, 1:2], q[:, 2:3]
    s = scoring
    p0 = s[0] * q0 + s[1] * q1 + s[2] * q2 + s[9]
    p1 = s[3] * q0 + s[4] * q1 + s[5] * q2 + s[10]
    p2 = s[6] * q0 + s[7] * q1 + s[8] * q2 + s[11]
    ex = p0 - x32 * p2
    ey = p1 - y32 * p2
    e2 = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = e2 / (p2 * p2)
    inside = (p2 > 0) & (ratio < t2)
    outlier_w32 = w32 if outlier_w32 is None else outlier_w32
    term = np.where(inside, w32 * ratio, outlier_w32 * t2)
    cost = term.astype(np.float64).sum(axis=1)
    return cost, (inside & usable).sum(axis=1)


def _inliers(
    cam: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    usable: np.ndarray,
    points: np.ndarray,
    t2: float,
) -> np.ndarray:
    """(R, V) views whose normalised residual at ``points`` (R, 3) is under threshold."""
    p = to_camera(cam, points[:, None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = p[..., 0] / p[..., 2] - xs
        ey = p[..., 1] / p[..., 2] - ys
        inside = ex * ex + ey * ey < t2
    return usable & (p[..., 2] > 0.0) & inside


def _refit(
    cam: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    mask: np.ndarray,
    points: np.ndarray,
    depth_weighted: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``fit_numba.refit_masked``: (R, 3) new points and (R,) ok."""
    depth = to_camera(cam, points[:, None, :])[..., 2] if depth_weighted else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(mask, ws * cam[:, COL_FOCAL] ** 2 / (depth * depth), 0.0)
    r = [cam[:, i] for i in range(9)]
    t0, t1, t2 = cam[:, COL_T], cam[:, COL_T + 1], cam[:, COL_T + 2]
    a0, a1, a2 = xs * r[6] - r[0], xs * r[7] - r[1], xs * r[8] - r[2]
    c0, c1, c2 = ys * r[6] - r[3], ys * r[7] - r[4], ys * r[8] - r[5]
    ba, bc = t0 - xs * t2, t1 - ys * t2

    def total(values: np.ndarray) -> np.ndarray:
        return (g * values).sum(axis=1)

    m00, m01, m02 = total(a0 * a0 + c0 * c0), total(a0 * a1 + c0 * c1), total(a0 * a2 + c0 * c2)
    m11, m12, m22 = total(a1 * a1 + c1 * c1), total(a1 * a2 + c1 * c2), total(a2 * a2 + c2 * c2)
    r0, r1, r2 = total(a0 * ba + c0 * bc), total(a1 * ba + c1 * bc), total(a2 * ba + c2 * bc)
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    ok = det > MIN_RELATIVE_DETERMINANT * ((m00 + m11 + m22) / 3.0) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (
            np.stack(
                [
                    i00 * r0 + i01 * r1 + i02 * r2,
                    i01 * r0 + i11 * r1 + i12 * r2,
                    i02 * r0 + i12 * r1 + i22 * r2,
                ],
                axis=1,
            )
            / det[:, None]
        )
    return out, ok


def local_optimise(
    cam: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    points: np.ndarray,
    t2: float,
    required: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised ``fit_numba.local_optimise``: (R, 3) points, (R, V) mask, (R,) count (0 = failed).

    ``required`` (R,) is each problem's minimum final inlier count.
    """
    alive = np.ones(points.shape[0], dtype=bool)
    points = points.copy()
    for _ in range(LOCAL_OPTIMISATION_ROUNDS):
        mask = _inliers(cam, xs, ys, usable, points, t2)
        alive &= mask.sum(1) >= 2
        refitted, ok = _refit(
            cam, xs, ys, ws, mask & alive[:, None], np.where(alive[:, None], points, 0.0)
        )
        alive &= ok
        points = np.where(alive[:, None], refitted, points)
    mask = _inliers(cam, xs, ys, usable, points, t2)
    count = mask.sum(1)
    alive &= count >= required
    return points, mask & alive[:, None], np.where(alive, count, 0)


def fit_all_views(
    cam: np.ndarray, xs: np.ndarray, ys: np.ndarray, ws: np.ndarray, usable: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised ``fit_numba.fit_all_views``: (R, 3) points, (R, V) mask, (R,) count (0 = failed)."""
    count = usable.sum(1)
    alive = count >= 2
    points, ok = _refit(cam, xs, ys, ws, usable & alive[:, None], np.zeros((xs.shape[0], 3)), False)
    alive &= ok
    for _ in range(LOCAL_OPTIMISATION_ROUNDS):
        refitted, ok = _refit(
            cam, xs, ys, ws, usable & alive[:, None], np.where(alive[:, None], points, 0.0)
        )
        alive &= ok
        points = np.where(alive[:, None], refitted, points)
    return points, usable & alive[:, None], np.where(alive, count, 0)


def required_inliers(usable: np.ndarray, min_inliers: int) -> np.ndarray:
    """(R,) min(``min_inliers``, views present), at least 2, per problem."""
    return np.maximum(2, np.minimum(min_inliers, usable.sum(axis=-1)))


def ransac(
    arrays: RigArrays,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    t2: float,
    max_hypotheses: int,
    outlier_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Best two-view hypothesis per problem (most inliers, then least MSAC cost): (M, 3)
    points and (M,) found. ``outlier_weights`` (M, V): see ``_msac``."""
    cam, pairs = arrays.cameras, arrays.pairs
    n_rows = xs.shape[0]
    n_valid = usable.sum(1)
    x32, y32, w32 = xs.astype(np.float32), ys.astype(np.float32), ws.astype(np.float32)
    o32 = w32 if outlier_weights is None else outlier_weights.astype(np.float32)
    t2f = np.float32(t2)
    chosen, filled = _first_valid_pairs(usable, pairs, max_hypotheses)
    best = np.zeros((n_rows, 3))
    best_cost = np.full(n_rows, np.inf)
    best_count = np.full(n_rows, -1, dtype=np.int64)
    found = np.zeros(n_rows, dtype=bool)
    budget = np.full(n_rows, max_hypotheses, dtype=np.int64)
    for slot in range(max_hypotheses):
        rows = np.flatnonzero(filled[:, slot] & (slot < budget) & (n_valid >= 2))
        if rows.size == 0:
            break
        a, b = pairs[chosen[rows, slot], 0], pairs[chosen[rows, slot], 1]
        points, ok = _midpoints(cam, a, xs[rows, a], ys[rows, a], b, xs[rows, b], ys[rows, b])
        rows, points = rows[ok], points[ok]
        cost, count = _msac(
            arrays.scoring, x32[rows], y32[rows], w32[rows], usable[rows], points, t2f, o32[rows]
        )
        better = (count > best_count[rows]) | ((count == best_count[rows]) & (cost < best_cost[rows]))
        rows, points, cost, count = rows[better], points[better], cost[better], count[better]
        best[rows], best_cost[rows], best_count[rows], found[rows] = points, cost, count, True
        budget[rows] = _required_hypotheses(count, n_valid[rows], max_hypotheses)
    return best, found


def _fit_chunk(
    arrays: RigArrays,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    t2: float,
    max_hypotheses: int,
    min_inliers: int,
    all_views: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if all_views:
        return fit_all_views(arrays.cameras, xs, ys, ws, usable)
    points, found = ransac(arrays, xs, ys, ws, usable, t2, max_hypotheses)
    out_points = np.zeros_like(points)
    out_mask = np.zeros_like(usable)
    out_count = np.zeros(points.shape[0], dtype=np.int64)
    rows = np.flatnonzero(found)
    if rows.size:
        p, m, c = local_optimise(
            arrays.cameras,
            xs[rows],
            ys[rows],
            ws[rows],
            usable[rows],
            points[rows],
            t2,
            required_inliers(usable[rows], min_inliers),
        )
        out_points[rows], out_mask[rows], out_count[rows] = p, m, c
    return out_points, out_mask, out_count


def frame_outlier_weights(usable: np.ndarray, masks: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(F, V) the extra MSAC outlier weight of each view in each frame (ransac_common, 4b):
    TRUSTED_VIEW_PENALTY where the view was rejected from fewer than
    SUSPECT_MIN_REJECTIONS of the frame's well-supported landmarks, else 0."""
    support = (counts >= FRAME_EVIDENCE_MIN_INLIERS)[..., None] & usable  # (F, J, V)
    rejected = (support & ~masks).sum(axis=1)
    return np.where(rejected < SUSPECT_MIN_REJECTIONS, TRUSTED_VIEW_PENALTY, 0.0)


def _frame_prior_refit(
    arrays: RigArrays,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    fitted: np.ndarray,
    masks: np.ndarray,
    counts: np.ndarray,
    t2: float,
    max_hypotheses: int,
    min_inliers: int,
) -> None:
    """Redraw the two-view fits of landmarks that more views saw, with the frame's evidence
    about each view (ransac_common, step 4b). Arrays are in (F, J, V) layout, updated in place.
    """
    weights = frame_outlier_weights(usable, masks, counts)
    frames, joints = np.nonzero((counts == 2) & (usable.sum(axis=2) >= 3))
    if frames.size == 0:
        return
    x, y, w, ok = xs[frames, joints], ys[frames, joints], ws[frames, joints], usable[frames, joints]
    # float32 as the compiled kernel adds them, so that both backends rank alike
    outlier_weights = np.where(
        ok, w.astype(np.float32) + weights[frames].astype(np.float32), np.float32(0.0)
    )
    points, found = ransac(arrays, x, y, w, ok, t2, max_hypotheses, outlier_weights)
    rows = np.flatnonzero(found)
    if rows.size == 0:
        return
    p, m, c = local_optimise(
        arrays.cameras, x[rows], y[rows], w[rows], ok[rows], points[rows], t2,
        required_inliers(ok[rows], min_inliers),
    )  # fmt: skip
    keep = c > 0
    f, j = frames[rows[keep]], joints[rows[keep]]
    fitted[f, j], masks[f, j], counts[f, j] = p[keep], m[keep], c[keep]


def _resolve_pair(
    cam: np.ndarray,
    right: int,
    left: int,
    t2: float,
    min_inliers: int,
    all_views: bool,
    xs: np.ndarray,
    ys: np.ndarray,
    ws: np.ndarray,
    usable: np.ndarray,
    source: np.ndarray,
    fitted: np.ndarray,
    masks: np.ndarray,
    counts: np.ndarray,
    out_swapped: np.ndarray,
) -> None:
    """Relabel one symmetric pair per view where swapping fits better, then refit both.

    Arrays are in (F, J, V) layout and are updated in place; ``out_swapped`` is (F, V, J).
    """
    frames = np.flatnonzero((counts[:, right] > 0) & (counts[:, left] > 0))
    if frames.size == 0:
        return
    swap = choose_swaps(
        cam,
        fitted[frames, right],
        fitted[frames, left],
        (xs[frames, right], ys[frames, right], usable[frames, right]),
        (xs[frames, left], ys[frames, left], usable[frames, left]),
        t2,
    )
    changed = swap.any(axis=1)
    frames, swap = frames[changed], swap[changed]
    if frames.size == 0:
        return
    for array in (xs, ys, ws, usable, source):
        a, b = array[frames, right], array[frames, left]
        array[frames, right] = np.where(swap, b, a)
        array[frames, left] = np.where(swap, a, b)
    out_swapped[frames, :, right] |= swap
    out_swapped[frames, :, left] |= swap
    for j in (right, left):
        if all_views:
            refitted = fit_all_views(cam, xs[frames, j], ys[frames, j], ws[frames, j], usable[frames, j])
        else:
            refitted = local_optimise(
                cam,
                xs[frames, j],
                ys[frames, j],
                ws[frames, j],
                usable[frames, j],
                fitted[frames, j],
                t2,
                required_inliers(usable[frames, j], min_inliers),
            )
        fitted[frames, j], masks[frames, j], counts[frames, j] = refitted


def triangulate_frames(
    points2d: np.ndarray,
    confidence: np.ndarray | None,
    arrays: RigArrays,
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
    """Same contract as ``ransac_numba.triangulate_frames`` (outputs preallocated)."""
    cam = arrays.cameras
    n_frames, n_views, n_joints = points2d.shape[:3]
    t2 = threshold_rad * threshold_rad
    # (F, J, V) layout: one row of V views per problem.
    u = np.ascontiguousarray(points2d[..., 0].transpose(0, 2, 1))
    v = np.ascontiguousarray(points2d[..., 1].transpose(0, 2, 1))
    c = np.ones_like(u) if confidence is None else confidence.transpose(0, 2, 1).astype(np.float64)
    width, height = cam[:, COL_WIDTH], cam[:, COL_HEIGHT]
    margin = IMAGE_MARGIN_FRACTION
    with np.errstate(invalid="ignore"):
        inside = (
            (-margin * width <= u)
            & (u <= (1.0 + margin) * width)
            & (-margin * height <= v)
            & (v <= (1.0 + margin) * height)
        )
    x, y = undistort(cam, np.where(inside, u, np.nan), np.where(inside, v, np.nan))
    usable = inside & (c > 0.0) & np.isfinite(x) & np.isfinite(y)
    xs, ys, ws = (np.where(usable, a, 0.0) for a in (x, y, c))
    flat = (n_frames * n_joints, n_views)
    fitted = np.zeros((n_frames * n_joints, 3))
    masks = np.zeros(flat, dtype=bool)
    counts = np.zeros(n_frames * n_joints, dtype=np.int64)
    xf, yf, wf, uf = (a.reshape(flat) for a in (xs, ys, ws, usable))
    for start in range(0, flat[0], CHUNK_PROBLEMS):
        part = slice(start, start + CHUNK_PROBLEMS)
        fitted[part], masks[part], counts[part] = _fit_chunk(
            arrays, xf[part], yf[part], wf[part], uf[part], t2, max_hypotheses, min_inliers, all_views
        )
    fitted = fitted.reshape(n_frames, n_joints, 3)
    masks = masks.reshape(n_frames, n_joints, n_views)
    counts = counts.reshape(n_frames, n_joints)
    if not all_views:
        _frame_prior_refit(
            arrays, xs, ys, ws, usable, fitted, masks, counts, t2, max_hypotheses, min_inliers
        )
    source = np.broadcast_to(np.arange(n_joints)[None, :, None], xs.shape).copy()
    for right, left in swap_pairs:
        _resolve_pair(
            cam,
            int(right),
            int(left),
            t2,
            min_inliers,
            all_views,
            xs,
            ys,
            ws,
            usable,
            source,
            fitted,
            masks,
            counts,
            out_swapped,
        )
    valid = counts > 0
    out_n_inliers[:] = counts
    out_points[:] = np.where(valid[..., None], fitted, np.nan)
    out_inliers[:] = (masks & valid[..., None]).transpose(0, 2, 1)
    reprojected = project(cam, fitted)  # (F, J, V, 2)
    observed = np.take_along_axis(
        points2d.transpose(0, 2, 1, 3), source[..., None].repeat(2, axis=-1), axis=1
    )
    with np.errstate(invalid="ignore"):
        distance = np.hypot(*(reprojected - observed).transpose(3, 0, 1, 2))
        total = np.where(masks, distance, 0.0).sum(axis=2)
        out_error_inliers[:] = np.where(valid, total / np.maximum(counts, 1), np.nan)
        present = usable.sum(axis=2)
        total = np.where(usable, distance, 0.0).sum(axis=2)
        out_n_present[:] = present
        out_error_present[:] = np.where(valid, total / np.maximum(present, 1), np.nan)
