"""Compiled solver of the causal refiner's window: the objective of ``refine_problem``, fast.

The same objective and the same damped Gauss-Newton iteration as
:class:`inference.geometry.refine_problem.SequenceProblem` with
:func:`inference.geometry.gauss_newton.solve_robust_least_squares` (reprojection with a
robust loss per residual row, limbs, second-difference smoothness over prefix + window,
weak anchor; IRLS weights, Levenberg-Marquardt damping of the normal matrix's diagonal,
a step kept only if it lowers the cost, the same stopping rules), but one compiled
call per window with no sparse matrices, where the reference builds a scipy CSR
Jacobian and factorises a banded normal matrix (bandwidth ~80) every iteration.

Why it is fast: the normal matrix ``H`` of a window has a structure that a general
sparse solver does not see. Reprojection and the anchor only touch one point's 3x3
block; a limb couples two points of one frame through a rank-1 3x3 block; smoothness is
``S ⊗ I`` with ``S`` the (F, F) pentadiagonal matrix of the second differences, the same
for every coordinate. So ``H v`` costs ~20 multiply-adds per unknown, and the damped
Newton step is solved by conjugate gradients preconditioned with the exact solve of each
landmark's time chain (its 3F unknowns: the point blocks and ``S``, a banded system of
bandwidth 6), which leaves only the limb coupling to the iterations (while the window
has no smoothness term yet, each frame's dense block preconditions instead, which is a
direct solve). Solved to a relative residual of 1e-10, the step is the direct solve's to
rounding. Cauchy's logs are summed as the log of a running product. The damping
constants are gauss_newton's (a test holds them equal).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from inference.geometry.lens_numba import undistort_point
from inference.geometry.packed_cameras import COL_DIST, COL_FISHEYE, COL_FX, COL_FY, COL_SKEW

LOSS_LINEAR, LOSS_SOFT_L1, LOSS_CAUCHY = 0, 1, 2
_MIN_DEPTH_M = 1e-3  # as refine_problem: depth kept positive inside the solver
_INITIAL_DAMPING = 1e-4  # as gauss_newton
_DAMPING_DOWN = 0.3
_DAMPING_UP = 10.0
_MAX_DAMPING = 1e8
_DIAGONAL_FLOOR = 1e-12
_CG_TOLERANCE = 1e-10  # relative residual of the damped Newton system: the direct solve to rounding
_CG_MAX_ITERATIONS = 300
_BAND = 6  # chain preconditioner: unknown (f, c) couples to (f, c') and (f +- 2, c): 3 * 2 apart

# The inner kernels see only finite numbers (depth is clamped, unknown limbs are left out
# by the caller), so they may use every fast-math flag; the driver, which checks a trial
# cost for NaN and infinity, keeps the IEEE semantics it needs.
_jit = nb.njit(cache=True, fastmath=True, error_model="numpy")
# The evaluation may meet a wild trial step (an infinite cost, which the driver rejects):
# fast maths but IEEE infinities and NaN.
_finite_jit = nb.njit(cache=True, fastmath={"reassoc", "contract", "arcp", "afn", "nsz"}, error_model="numpy")
_guarded_jit = nb.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")


@_jit
def _rho(loss: int, c2: float, z: float) -> tuple[float, float]:
    """rho(z) and rho'(z) of squared residual z (scipy's convention, scale^2 = c2)."""
    if loss == LOSS_CAUCHY:
        u = 1.0 + z / c2
        return c2 * np.log(u), 1.0 / u
    if loss == LOSS_SOFT_L1:
        root = np.sqrt(1.0 + z / c2)
        return 2.0 * c2 * (root - 1.0), 1.0 / root
    return z, 1.0


@_jit
def _gather(ring_target, ring_metric, ring_observed, slots):
    """The window's observations that carry weight, as flat arrays in (frame, view,
    landmark) order: frame, view, landmark indices, (n, 2) targets, (n, 2, 2) metrics."""
    n_views, n_landmarks = ring_observed.shape[1], ring_observed.shape[2]
    n = 0
    for f in range(slots.size):
        for v in range(n_views):
            for j in range(n_landmarks):
                if ring_observed[slots[f], v, j]:
                    n += 1
    frame = np.empty(n, np.int64)
    view = np.empty(n, np.int64)
    landmark = np.empty(n, np.int64)
    target = np.empty((n, 2))
    metric = np.empty((n, 2, 2))
    i = 0
    for f in range(slots.size):
        slot = slots[f]
        for v in range(n_views):
            for j in range(n_landmarks):
                if ring_observed[slot, v, j]:
                    frame[i], view[i], landmark[i] = f, v, j
                    target[i, 0], target[i, 1] = ring_target[slot, v, j, 0], ring_target[slot, v, j, 1]
                    for a in range(2):
                        for b in range(2):
                            metric[i, a, b] = ring_metric[slot, v, j, a, b]
                    i += 1
    return frame, view, landmark, target, metric


@_finite_jit
def _evaluate(x, anchor, prefix, rot, trans, frame, view, landmark, target, metric, parents, children, lengths,
              smooth_d, smooth_s, params, want_normal, blocks, limb_blocks, gradient):
    """The cost at x (F, J, 3); with ``want_normal`` also the IRLS normal equations there,
    in one pass: point blocks (J, F, 3, 3), limb blocks (E, F, 3, 3: the child-parent
    coupling, subtracted) and gradient (J, F, 3), landmark-major so that each landmark's
    time chain is contiguous."""
    loss, c2 = int(params[0]), params[1] * params[1]
    limb_sigma, smooth_sigma, anchor_sigma = params[2], params[3], params[4]
    n_frames, n_landmarks = x.shape[0], x.shape[1]
    if want_normal:
        blocks[:] = 0.0
        limb_blocks[:] = 0.0
        gradient[:] = 0.0
    total = 0.0
    product, log_sum = 1.0, 0.0  # Cauchy's logs, see below
    for i in range(frame.size):
        f, v, j = frame[i], view[i], landmark[i]
        x0, x1, x2 = x[f, j, 0], x[f, j, 1], x[f, j, 2]
        cx = rot[v, 0, 0] * x0 + rot[v, 0, 1] * x1 + rot[v, 0, 2] * x2 + trans[v, 0]
        cy = rot[v, 1, 0] * x0 + rot[v, 1, 1] * x1 + rot[v, 1, 2] * x2 + trans[v, 1]
        cz = max(rot[v, 2, 0] * x0 + rot[v, 2, 1] * x1 + rot[v, 2, 2] * x2 + trans[v, 2], _MIN_DEPTH_M)
        inv_z = 1.0 / cz
        px, py = cx * inv_z, cy * inv_z
        ox, oy = px - target[i, 0], py - target[i, 1]
        m00, m01, m10, m11 = metric[i, 0, 0], metric[i, 0, 1], metric[i, 1, 0], metric[i, 1, 1]
        r0 = m00 * ox + m01 * oy
        r1 = m10 * ox + m11 * oy
        z0, z1 = r0 * r0, r1 * r1
        if loss == LOSS_CAUCHY:
            # rho = c2 log(u): sum the logs as the log of a running product (u >= 1), one
            # log per ~100 observations instead of two per observation.
            u0, u1 = 1.0 + z0 / c2, 1.0 + z1 / c2
            w0, w1 = 1.0 / u0, 1.0 / u1
            q = u0 * u1
            if product > 1e150 or q > 1e150:
                log_sum += np.log(product)
                product = 1.0
            product *= q
        else:
            rho0, w0 = _rho(loss, c2, z0)
            rho1, w1 = _rho(loss, c2, z1)
            total += rho0 + rho1
        if want_normal:
            # metric @ d(pi)/d(cam) @ R = (metric @ R[:2] - (metric @ p) R[2]) / z
            mp0 = m00 * px + m01 * py
            mp1 = m10 * px + m11 * py
            ja0 = (m00 * rot[v, 0, 0] + m01 * rot[v, 1, 0] - mp0 * rot[v, 2, 0]) * inv_z
            ja1 = (m00 * rot[v, 0, 1] + m01 * rot[v, 1, 1] - mp0 * rot[v, 2, 1]) * inv_z
            ja2 = (m00 * rot[v, 0, 2] + m01 * rot[v, 1, 2] - mp0 * rot[v, 2, 2]) * inv_z
            jb0 = (m10 * rot[v, 0, 0] + m11 * rot[v, 1, 0] - mp1 * rot[v, 2, 0]) * inv_z
            jb1 = (m10 * rot[v, 0, 1] + m11 * rot[v, 1, 1] - mp1 * rot[v, 2, 1]) * inv_z
            jb2 = (m10 * rot[v, 0, 2] + m11 * rot[v, 1, 2] - mp1 * rot[v, 2, 2]) * inv_z
            wr0, wr1 = w0 * r0, w1 * r1
            g = gradient[j, f]
            g[0] += ja0 * wr0 + jb0 * wr1
            g[1] += ja1 * wr0 + jb1 * wr1
            g[2] += ja2 * wr0 + jb2 * wr1
            h = blocks[j, f]
            h[0, 0] += w0 * ja0 * ja0 + w1 * jb0 * jb0
            h[0, 1] += w0 * ja0 * ja1 + w1 * jb0 * jb1
            h[0, 2] += w0 * ja0 * ja2 + w1 * jb0 * jb2
            h[1, 1] += w0 * ja1 * ja1 + w1 * jb1 * jb1
            h[1, 2] += w0 * ja1 * ja2 + w1 * jb1 * jb2
            h[2, 2] += w0 * ja2 * ja2 + w1 * jb2 * jb2
    if loss == LOSS_CAUCHY:
        total += c2 * (log_sum + np.log(product))
    inv_limb2 = 1.0 / (limb_sigma * limb_sigma)
    for f in range(n_frames):
        for e in range(parents.size):
            ch, pa = children[e], parents[e]
            dx = x[f, ch, 0] - x[f, pa, 0]
            dy = x[f, ch, 1] - x[f, pa, 1]
            dz = x[f, ch, 2] - x[f, pa, 2]
            length = np.sqrt(dx * dx + dy * dy + dz * dz)
            r = (length - lengths[e]) / limb_sigma
            total += r * r
            if want_normal:
                scale = 1.0 / max(length, 1e-9)
                u = (dx * scale, dy * scale, dz * scale)
                for a in range(3):
                    gradient[ch, f, a] += u[a] / limb_sigma * r
                    gradient[pa, f, a] -= u[a] / limb_sigma * r
                    for b in range(a, 3):
                        outer = u[a] * u[b] * inv_limb2
                        blocks[ch, f, a, b] += outer
                        blocks[pa, f, a, b] += outer
                        limb_blocks[e, f, a, b] = outer
                        limb_blocks[e, f, b, a] = outer
    n_prefix = prefix.shape[0]
    first = max(1, n_prefix)
    for c in range(smooth_d.shape[0]):  # second differences: centre index in prefix + window
        centre = c + first
        for j in range(n_landmarks):
            for k in range(3):
                s = 0.0
                for o in range(3):
                    g = centre - 1 + o
                    value = prefix[g, j, k] if g < n_prefix else x[g - n_prefix, j, k]
                    s += smooth_d[c, o] * value
                s /= smooth_sigma
                total += s * s
                if want_normal:
                    for o in range(3):
                        g = centre - 1 + o
                        if g >= n_prefix:
                            gradient[j, g - n_prefix, k] += smooth_d[c, o] / smooth_sigma * s
    inv_anchor2 = 1.0 / (anchor_sigma * anchor_sigma)
    for f in range(n_frames):
        for j in range(n_landmarks):
            for k in range(3):
                r = (x[f, j, k] - anchor[f, j, k]) / anchor_sigma
                total += r * r
                if want_normal:
                    gradient[j, f, k] += r / anchor_sigma
                    blocks[j, f, k, k] += inv_anchor2 + smooth_s[f, f]
    if want_normal:  # the blocks are symmetric: mirror the upper triangle filled above
        for j in range(n_landmarks):
            for f in range(n_frames):
                h = blocks[j, f]
                h[1, 0], h[2, 0], h[2, 1] = h[0, 1], h[0, 2], h[1, 2]
    return 0.5 * total


@_jit
def _apply(blocks, diagonal, limb_blocks, parents, children, smooth_s, vec, out):
    """out = H_damped @ vec, all landmark-major (J, F, 3): point blocks with the damped
    diagonal, smoothness S ⊗ I, and the limbs' child-parent coupling."""
    n_landmarks, n_frames = vec.shape[0], vec.shape[1]
    for j in range(n_landmarks):
        for f in range(n_frames):
            v0, v1, v2 = vec[j, f, 0], vec[j, f, 1], vec[j, f, 2]
            b = blocks[j, f]
            s0 = diagonal[j, f, 0] * v0 + b[0, 1] * v1 + b[0, 2] * v2
            s1 = b[1, 0] * v0 + diagonal[j, f, 1] * v1 + b[1, 2] * v2
            s2 = b[2, 0] * v0 + b[2, 1] * v1 + diagonal[j, f, 2] * v2
            for g in range(max(0, f - 2), min(n_frames, f + 3)):
                if g != f:
                    coefficient = smooth_s[f, g]
                    s0 += coefficient * vec[j, g, 0]
                    s1 += coefficient * vec[j, g, 1]
                    s2 += coefficient * vec[j, g, 2]
            out[j, f, 0], out[j, f, 1], out[j, f, 2] = s0, s1, s2
    for e in range(parents.size):
        ch, pa = children[e], parents[e]
        for f in range(n_frames):
            lb = limb_blocks[e, f]
            for a in range(3):
                out[ch, f, a] -= lb[a, 0] * vec[pa, f, 0] + lb[a, 1] * vec[pa, f, 1] + lb[a, 2] * vec[pa, f, 2]
                out[pa, f, a] -= lb[a, 0] * vec[ch, f, 0] + lb[a, 1] * vec[ch, f, 1] + lb[a, 2] * vec[ch, f, 2]


@_jit
def _factor_chains(blocks, diagonal, smooth_s, chains):
    """Banded Cholesky of each landmark's time chain: unknowns (f, c) in that order, the
    point blocks with the damped diagonal plus S ⊗ I. chains (J, 3F, _BAND + 1): row i
    holds L[i, i - _BAND .. i - 1] and, last, 1 / L[i, i]."""
    n_landmarks, n_frames = blocks.shape[0], blocks.shape[1]
    n = 3 * n_frames
    for j in range(n_landmarks):
        factor = chains[j]
        factor[:] = 0.0
        for f in range(n_frames):  # the matrix's lower band first
            for a in range(3):
                row = 3 * f + a
                for b in range(a):
                    factor[row, _BAND + b - a] = blocks[j, f, a, b]
                factor[row, _BAND] = diagonal[j, f, a]
                for g in range(max(0, f - 2), f):
                    factor[row, _BAND + 3 * (g - f)] = smooth_s[f, g]
        for row in range(n):
            low = max(0, row - _BAND)
            for col in range(low, row + 1):
                value = factor[row, _BAND + col - row]
                for k in range(max(low, col - _BAND), col):
                    value -= factor[row, _BAND + k - row] * factor[col, _BAND + k - col]
                if col == row:
                    factor[row, _BAND] = 1.0 / np.sqrt(max(value, 1e-300))
                else:
                    factor[row, _BAND + col - row] = value * factor[col, _BAND]


@_jit
def _precondition(chains, residual, out):
    """out = (chain blocks)^-1 residual, (J, F, 3) landmark-major, each chain contiguous."""
    n_landmarks = residual.shape[0]
    n = residual.shape[1] * 3
    for j in range(n_landmarks):
        factor = chains[j]
        r = residual[j].reshape(n)
        y = out[j].reshape(n)
        for row in range(_BAND):  # L y = r; the first rows have a shorter band
            s = r[row]
            for k in range(1, row + 1):
                s -= factor[row, _BAND - k] * y[row - k]
            y[row] = s * factor[row, _BAND]
        for row in range(_BAND, n):
            s = r[row]
            for k in range(1, _BAND + 1):  # a fixed trip count: unrolled
                s -= factor[row, _BAND - k] * y[row - k]
            y[row] = s * factor[row, _BAND]
        for row in range(n - 1, n - 1 - _BAND, -1):  # L^T z = y
            s = y[row]
            for k in range(1, n - row):
                s -= factor[row + k, _BAND - k] * y[row + k]
            y[row] = s * factor[row, _BAND]
        for row in range(n - 1 - _BAND, -1, -1):
            s = y[row]
            for k in range(1, _BAND + 1):
                s -= factor[row + k, _BAND - k] * y[row + k]
            y[row] = s * factor[row, _BAND]


@_jit
def _factor_frames(blocks, diagonal, limb_blocks, parents, children, frames):
    """Dense Cholesky of each frame's (3J, 3J) block: point blocks with the damped diagonal
    and the limbs' coupling. Without smoothness (a window of one or two frames and no
    prefix) these blocks are the whole matrix, so preconditioning with them solves it."""
    n_landmarks, n_frames = blocks.shape[0], blocks.shape[1]
    n = 3 * n_landmarks
    for f in range(n_frames):
        m = frames[f]
        m[:] = 0.0
        for j in range(n_landmarks):
            for a in range(3):
                for b in range(3):
                    m[3 * j + a, 3 * j + b] = diagonal[j, f, a] if a == b else blocks[j, f, a, b]
        for e in range(parents.size):
            ch, pa = children[e], parents[e]
            for a in range(3):
                for b in range(3):
                    m[3 * ch + a, 3 * pa + b] -= limb_blocks[e, f, a, b]
                    m[3 * pa + a, 3 * ch + b] -= limb_blocks[e, f, b, a]
        for col in range(n):  # in place, lower triangle; the diagonal holds 1 / L[i, i]
            value = m[col, col]
            for k in range(col):
                value -= m[col, k] * m[col, k]
            inv = 1.0 / np.sqrt(max(value, 1e-300))
            m[col, col] = inv
            for row in range(col + 1, n):
                value = m[row, col]
                for k in range(col):
                    value -= m[row, k] * m[col, k]
                m[row, col] = value * inv


@_jit
def _precondition_frames(frames, residual, out):
    n_landmarks, n_frames = residual.shape[0], residual.shape[1]
    n = 3 * n_landmarks
    y = np.empty(n)
    for f in range(n_frames):
        m = frames[f]
        for row in range(n):
            s = residual[row // 3, f, row % 3]
            for k in range(row):
                s -= m[row, k] * y[k]
            y[row] = s * m[row, row]
        for row in range(n - 1, -1, -1):
            s = y[row]
            for k in range(row + 1, n):
                s -= m[k, row] * y[k]
            y[row] = s * m[row, row]
        for row in range(n):
            out[row // 3, f, row % 3] = y[row]


@_jit
def _dot(a, b):
    a1, b1 = a.reshape(a.size), b.reshape(b.size)
    s = 0.0
    for i in range(a1.size):
        s += a1[i] * b1[i]
    return s


@_jit
def _conjugate_gradients(blocks, diagonal, limb_blocks, parents, children, smooth_s, smooth, rhs, step, chains,
                         frames, work):
    """step with H_damped step = rhs (landmark-major); returns the iterations used.

    Preconditioner: each landmark's time chain where the window has smoothness, else
    (no coupling between frames) each frame's block, which makes it a direct solve."""
    if smooth:
        _factor_chains(blocks, diagonal, smooth_s, chains)
    else:
        _factor_frames(blocks, diagonal, limb_blocks, parents, children, frames)
    residual, z, direction, h_direction = work[0], work[1], work[2], work[3]
    n = rhs.size
    s1, r1, z1, d1, h1 = step.reshape(n), residual.reshape(n), z.reshape(n), direction.reshape(n), h_direction.reshape(n)
    rhs1 = rhs.reshape(n)
    for i in range(n):
        s1[i] = 0.0
        r1[i] = rhs1[i]
    if smooth:
        _precondition(chains, residual, z)
    else:
        _precondition_frames(frames, residual, z)
    for i in range(n):
        d1[i] = z1[i]
    rz = _dot(residual, z)
    target = _CG_TOLERANCE * _CG_TOLERANCE * _dot(rhs, rhs)
    for iteration in range(_CG_MAX_ITERATIONS):
        if _dot(residual, residual) <= target:
            return iteration
        _apply(blocks, diagonal, limb_blocks, parents, children, smooth_s, direction, h_direction)
        curvature = _dot(direction, h_direction)
        if not curvature > 0.0:
            return iteration
        alpha = rz / curvature
        for i in range(n):
            s1[i] += alpha * d1[i]
            r1[i] -= alpha * h1[i]
        if smooth:
            _precondition(chains, residual, z)
        else:
            _precondition_frames(frames, residual, z)
        rz_next = _dot(residual, z)
        beta = rz_next / rz
        for i in range(n):
            d1[i] = z1[i] + beta * d1[i]
        rz = rz_next
    return _CG_MAX_ITERATIONS


@_guarded_jit
def solve_window(x0, anchor, prefix, rot, trans, ring_target, ring_metric, ring_observed, slots, parents, children,
                 lengths, smooth_d, smooth_s, params, max_iterations, step_tolerance, cost_tolerance):
    """(F, J, 3) start -> (minimiser, iterations, CG iterations in all).

    The window's evidence is read from ring buffers (R, V, J, ...) at ``slots`` (F,):
    ``ring_target`` undistorted normalised observations, ``ring_metric`` sqrt(weight)
    times the lens Jacobian (2, 2), ``ring_observed`` weight > 0. ``parents``,
    ``children``, ``lengths`` (E,) are the limbs of known length only; ``smooth_d`` (C, 3)
    the second-difference coefficients of the C centres (the first at prefix + window
    index max(1, P)) and ``smooth_s`` (F, F) the smoothness part of the normal matrix on
    the window's unknowns (:func:`second_differences`); ``params`` (loss code, scale_px,
    limb_sigma_m, smoothness_sigma_m, anchor_sigma_m).
    """
    frame, view, landmark, target, metric = _gather(ring_target, ring_metric, ring_observed, slots)
    x = x0.copy()
    n_frames, n_landmarks = x.shape[0], x.shape[1]
    blocks = np.empty((n_landmarks, n_frames, 3, 3))
    limb_blocks = np.empty((parents.size, n_frames, 3, 3))
    gradient = np.empty((n_landmarks, n_frames, 3))
    trial_blocks, trial_limb_blocks, trial_gradient = np.empty_like(blocks), np.empty_like(limb_blocks), np.empty_like(gradient)
    diagonal = np.empty((n_landmarks, n_frames, 3))
    raw_diagonal = np.empty((n_landmarks, n_frames, 3))
    rhs = np.empty((n_landmarks, n_frames, 3))
    step = np.empty((n_landmarks, n_frames, 3))
    work = np.empty((4, n_landmarks, n_frames, 3))
    chains = np.empty((n_landmarks, 3 * n_frames, _BAND + 1))
    smooth = smooth_d.shape[0] > 0
    frames = np.empty((0 if smooth else n_frames, 3 * n_landmarks, 3 * n_landmarks))
    x_trial = np.empty_like(x)
    # One pass gives a point's cost and its normal equations, so a trial that is kept
    # already carries the next iteration's system.
    cost = _evaluate(x, anchor, prefix, rot, trans, frame, view, landmark, target, metric, parents, children,
                     lengths, smooth_d, smooth_s, params, True, blocks, limb_blocks, gradient)
    damping = _INITIAL_DAMPING
    iterations = 0
    cg_total = 0
    for iteration in range(1, max_iterations + 1):
        iterations = iteration
        for j in range(n_landmarks):
            for f in range(n_frames):
                for k in range(3):
                    raw_diagonal[j, f, k] = max(blocks[j, f, k, k], _DIAGONAL_FLOOR)
                    rhs[j, f, k] = -gradient[j, f, k]
        accepted = False
        cost_trial = cost
        largest_step = 0.0
        want_normal = iteration < max_iterations
        while damping <= _MAX_DAMPING:
            for j in range(n_landmarks):
                for f in range(n_frames):
                    for k in range(3):
                        diagonal[j, f, k] = raw_diagonal[j, f, k] * (1.0 + damping)
            cg_total += _conjugate_gradients(blocks, diagonal, limb_blocks, parents, children, smooth_s, smooth,
                                             rhs, step, chains, frames, work)
            largest_step = 0.0
            for f in range(n_frames):
                for j in range(n_landmarks):
                    for k in range(3):
                        x_trial[f, j, k] = x[f, j, k] + step[j, f, k]
                        largest_step = max(largest_step, abs(step[j, f, k]))
            cost_trial = _evaluate(x_trial, anchor, prefix, rot, trans, frame, view, landmark, target, metric,
                                   parents, children, lengths, smooth_d, smooth_s, params, want_normal,
                                   trial_blocks, trial_limb_blocks, trial_gradient)
            if np.isfinite(cost_trial) and cost_trial <= cost:
                accepted = True
                break
            damping *= _DAMPING_UP
        if not accepted:
            break
        decrease = cost - cost_trial
        x[:] = x_trial
        cost = cost_trial
        blocks, trial_blocks = trial_blocks, blocks
        limb_blocks, trial_limb_blocks = trial_limb_blocks, limb_blocks
        gradient, trial_gradient = trial_gradient, gradient
        damping = max(damping * _DAMPING_DOWN, 1e-12)
        if largest_step < step_tolerance or decrease <= cost_tolerance * max(cost, 1e-300):
            break
    return x, iterations, cg_total


def second_differences(n_prefix: int, n_frames: int, smoothness_sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(C, 3) coefficients (1, -2, 1) of the window's centres, and the (F, F) smoothness
    block ``D_w^T D_w / sigma^2`` on the window's unknowns (prefix columns dropped)."""
    first = max(1, n_prefix)
    centres = np.arange(first, n_prefix + n_frames - 1)
    coefficients = np.tile(np.array([1.0, -2.0, 1.0]), (centres.size, 1))
    dense = np.zeros((centres.size, n_prefix + n_frames))
    for row, centre in enumerate(centres):
        dense[row, centre - 1 : centre + 2] = coefficients[row]
    window = dense[:, n_prefix:] / smoothness_sigma_m
    return coefficients, np.ascontiguousarray(window.T @ window)


@_guarded_jit
def column_nanmedians(history: np.ndarray, count: int) -> np.ndarray:
    """(H, E) ring of rows, the first ``count`` filled -> (E,) median of each column's
    finite values (NaN for none): ``np.nanmedian`` of those rows, without its masked-array
    machinery (~1 ms a call on 900 rows; this is ~50 us)."""
    n_columns = history.shape[1]
    out = np.empty(n_columns)
    buffer = np.empty(count)
    for e in range(n_columns):
        n = 0
        for row in range(count):
            value = history[row, e]
            if np.isfinite(value):
                buffer[n] = value
                n += 1
        out[e] = np.median(buffer[:n]) if n else np.nan
    return out


class RunningLimbMedian:
    """:class:`inference.geometry.limbs.RunningLimbLengths` (same history rule, same
    medians) over a preallocated ring, with the compiled median above."""

    def __init__(self, n_limbs: int, history_frames: int) -> None:
        if isinstance(history_frames, bool) or not isinstance(history_frames, int) or history_frames < 1:
            raise ValueError(f"history_frames must be an integer >= 1, got {history_frames!r}")
        self._history = np.full((history_frames, n_limbs), np.nan)
        self._count = 0
        self._next = 0
        self._lengths = np.full(n_limbs, np.nan)
        self._stale = False

    def update(self, lengths: np.ndarray) -> None:
        """Add one frame's (E,) limb lengths (NaN = not seen whole); a frame without any
        whole limb is not history."""
        if np.isfinite(lengths).any():
            self._history[self._next] = lengths
            self._next = (self._next + 1) % self._history.shape[0]
            self._count = min(self._count + 1, self._history.shape[0])
            self._stale = True

    @property
    def n_frames(self) -> int:
        return self._count

    @property
    def sightings(self) -> np.ndarray:
        """(E,) in how many frames of the history each limb was measured."""
        return np.isfinite(self._history[: self._count]).sum(axis=0)

    @property
    def lengths(self) -> np.ndarray:
        """(E,) median length of each limb over the history, metres (NaN: not yet seen)."""
        if self._stale:
            self._lengths = column_nanmedians(self._history, self._count)
            self._stale = False
        return self._lengths.copy()


@_guarded_jit
def _pixel_jacobian(cam: np.ndarray, v: int, x: float, y: float) -> tuple[float, float, float, float]:
    """d(distorted px)/d(normalised x, y) at one point: lens_numpy.pixel_jacobian's maths."""
    d0, d1, d2 = cam[v, COL_DIST], cam[v, COL_DIST + 1], cam[v, COL_DIST + 2]
    d3, d4 = cam[v, COL_DIST + 3], cam[v, COL_DIST + 4]
    if cam[v, COL_FISHEYE] != 0.0:
        r = np.hypot(x, y)
        if r < 1e-9:
            j11, j12, j22 = 1.0, 0.0, 1.0
        else:
            theta = np.arctan(r)
            t2 = theta * theta
            theta_d = theta * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3))))
            d_theta_d = 1.0 + t2 * (3.0 * d0 + t2 * (5.0 * d1 + t2 * (7.0 * d2 + t2 * 9.0 * d3)))
            scale = theta_d / r
            w = (d_theta_d / (1.0 + r * r) - scale) / r / r
            j11, j12, j22 = scale + w * x * x, w * x * y, scale + w * y * y
    else:
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d0 + r2 * (d1 + r2 * d4))
        d_radial = d0 + r2 * (2.0 * d1 + 3.0 * d4 * r2)
        j11 = radial + 2.0 * x * x * d_radial + 2.0 * d2 * y + 6.0 * d3 * x
        j12 = 2.0 * x * y * d_radial + 2.0 * d2 * x + 2.0 * d3 * y
        j22 = radial + 2.0 * y * y * d_radial + 6.0 * d2 * y + 2.0 * d3 * x
    fx, fy, skew = cam[v, COL_FX], cam[v, COL_FY], cam[v, COL_SKEW]
    return fx * j11 + skew * j12, fx * j12 + skew * j22, fy * j12, fy * j22


@_guarded_jit
def frame_evidence_into(cam, points2d, weight, target, metric, observed):
    """One frame's (V, J, 2) distorted pixels and (V, J) weights -> the solver's evidence,
    written into ``target`` (V, J, 2) undistorted normalised coordinates, ``metric``
    (V, J, 2, 2) sqrt(weight) times the lens Jacobian and ``observed`` (V, J) weight > 0
    (zeros where not observed): ``refine_problem.frame_evidence`` for the compiled path."""
    n_views, n_landmarks = weight.shape
    for v in range(n_views):
        for j in range(n_landmarks):
            u_px, v_px = points2d[v, j, 0], points2d[v, j, 1]
            w = weight[v, j]
            if w > 0.0 and np.isfinite(u_px) and np.isfinite(v_px):
                x, y = undistort_point(cam, v, u_px, v_px)
                a00, a01, a10, a11 = _pixel_jacobian(cam, v, x, y)
                root = np.sqrt(w)
                target[v, j, 0], target[v, j, 1] = x, y
                metric[v, j, 0, 0], metric[v, j, 0, 1] = root * a00, root * a01
                metric[v, j, 1, 0], metric[v, j, 1, 1] = root * a10, root * a11
                observed[v, j] = True
            else:
                target[v, j, 0] = target[v, j, 1] = 0.0
                metric[v, j, 0, 0] = metric[v, j, 0, 1] = metric[v, j, 1, 0] = metric[v, j, 1, 1] = 0.0
                observed[v, j] = False
