"""Levenberg-Marquardt bundle adjustment on the reduced camera system (Schur complement).

The normal equations of bundle adjustment are ``[[U, W], [W^T, V]] [dc; dv] = -[g_c; g_v]``:
U is block-diagonal over cameras (6 pose unknowns and, refining lenses, fx fy cx cy and
the distortion), V block-diagonal over views (a board's 6 pose unknowns, a point's 3),
and W non-zero only where a camera saw a view. Eliminating the views block by block
leaves the reduced camera system ``S = U - W V^-1 W^T`` (at most 15 unknowns a camera:
930 for 62 cameras), solved by one dense Cholesky factorisation; the views follow by
back-substitution. The work per iteration is linear in the corners plus the camera pairs
that share a view, so the time grows near linearly with cameras at a fixed number of
views a camera (SciPy's ``least_squares`` with LSMR, the previous solver, needs more and
longer inner iterations as the problem grows).

Jacobians are analytic (:func:`~inference.calibration.projection.projection_jacobian`);
rotations are updated on the left (``R <- exp([d]x) R``), so no Rodrigues derivative is
needed. The soft-L1 loss is applied by iteratively reweighted least squares on every
pixel residual (weights ``rho'``), which has the minimiser of SciPy's ``loss="soft_l1"``;
a step is kept only if it lowers the robust cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from inference.calibration.projection import project_camera_points, projection_jacobian

_INITIAL_DAMPING = 1e-4
_DAMPING_DOWN = 0.3
_DAMPING_UP = 10.0
_MAX_DAMPING = 1e10
_DIAGONAL_FLOOR = 1e-12
# Converged when a step lowers the cost by less than this share of it.
_COST_TOLERANCE = 1e-10
# Corners (and camera-pair blocks) per chunk of the normal equations: bounds the memory
# of the per-corner products (15 x 15 doubles each) to a few tens of MB.
_CHUNK = 16384


@dataclass
class State:
    """Every pose as rotation matrices (world-to-camera; board-to-world) and vectors."""

    cam_r: np.ndarray  # (C, 3, 3)
    cam_t: np.ndarray  # (C, 3)
    intr: np.ndarray  # (C, 9) pack_intrinsics order
    view_r: np.ndarray  # (V, 3, 3) identity for free points
    view_t: np.ndarray  # (V, 3)


@dataclass(frozen=True)
class Outcome:
    state: State
    residuals_px: np.ndarray  # (P, 2)
    evaluations: int
    converged: bool


def rotations(rvecs: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(rvecs, np.float64).reshape(-1, 3)).as_matrix()


def rotation_vectors(matrices: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(matrices).as_rotvec()


def _indicator(rows: np.ndarray, n_rows: int) -> csr_matrix:
    """(n_rows, len(rows)) sparse 0/1 matrix summing column k into row rows[k]."""
    return csr_matrix(
        (np.ones(rows.size), (rows, np.arange(rows.size))), shape=(n_rows, rows.size)
    )


class ReducedCameraSystem:
    """The constant structure of one bundle adjustment problem, and its solver.

    ``cam_free`` (C, Kc) marks each camera's free columns (rotation 3, translation 3, then
    ``Kc - 6`` intrinsics in pack order); ``view_free`` (V,) the free views. ``anchor``
    (i, j, distance, weight) adds the residual ``weight * (|centre_i - centre_j| - distance)``.
    ``pixel_sigma`` (P,) divides each corner's residual (its relative uncertainty; 1 if None).
    """

    def __init__(
        self,
        cam_index: np.ndarray,
        view_index: np.ndarray,
        local_points: np.ndarray,
        pixels: np.ndarray,
        fisheye: np.ndarray,
        cam_free: np.ndarray,
        view_free: np.ndarray,
        *,
        points_only: bool,
        loss_scale: float,
        anchor: tuple[int, int, float, float] | None,
        pixel_sigma: np.ndarray | None = None,
    ) -> None:
        self.ci = np.asarray(cam_index, np.intp)
        self.vi = np.asarray(view_index, np.intp)
        self.local = np.asarray(local_points, np.float64)
        self.pixels = np.asarray(pixels, np.float64)
        self.fisheye = np.asarray(fisheye, bool)
        self.cam_free = np.asarray(cam_free, bool)
        self.view_free = np.asarray(view_free, bool)
        self.points_only = points_only
        self.loss_scale = loss_scale
        self.anchor = anchor
        self.inv_sigma = (
            np.ones(self.ci.size) if pixel_sigma is None else 1.0 / np.asarray(pixel_sigma, np.float64)
        )[:, None]
        self.n_cam, self.kc = self.cam_free.shape
        self.n_view = self.view_free.size
        self.kv = 3 if points_only else 6
        n = self.ci.size
        # Observations: the distinct (camera, view) pairs; W has one block for each.
        key = self.ci * self.n_view + self.vi
        obs_key, self.obs_of_corner = np.unique(key, return_inverse=True)
        self.obs_cam, self.obs_view = obs_key // self.n_view, obs_key % self.n_view
        self.n_obs = obs_key.size
        self.chunks = [slice(s, min(s + _CHUNK, n)) for s in range(0, n, _CHUNK)]
        self.to_cam = [_indicator(self.ci[c], self.n_cam) for c in self.chunks]
        self.to_view = [_indicator(self.vi[c], self.n_view) for c in self.chunks]
        self.to_obs = [_indicator(self.obs_of_corner[c], self.n_obs) for c in self.chunks]
        self.obs_to_cam = _indicator(self.obs_cam, self.n_cam)
        self.obs_to_view = _indicator(self.obs_view, self.n_view)
        self._pairs()
        self.free_columns = np.flatnonzero(self.cam_free.ravel())

    def _pairs(self) -> None:
        """Observation pairs (a, b) sharing a free view, camera a <= camera b: the blocks
        of W V^-1 W^T, and where each lands in the (C, C) grid of camera blocks."""
        useful = self.view_free[self.obs_view] & self.cam_free[self.obs_cam].any(axis=1)
        obs = np.flatnonzero(useful)
        obs = obs[np.argsort(self.obs_view[obs], kind="stable")]
        _, starts, counts = np.unique(self.obs_view[obs], return_index=True, return_counts=True)
        first, second = [], []
        for start, count in zip(starts, counts, strict=True):
            i, j = np.triu_indices(int(count))
            first.append(obs[start + i])
            second.append(obs[start + j])
        a = np.concatenate(first) if first else np.zeros(0, np.intp)
        b = np.concatenate(second) if second else np.zeros(0, np.intp)
        swap = self.obs_cam[a] > self.obs_cam[b]
        a, b = np.where(swap, b, a), np.where(swap, a, b)
        self.pair_a, self.pair_b = a, b
        block = self.obs_cam[a] * self.n_cam + self.obs_cam[b]
        self.pair_chunks = [slice(s, min(s + _CHUNK, a.size)) for s in range(0, a.size, _CHUNK)]
        self.pair_to_block = [_indicator(block[c], self.n_cam * self.n_cam) for c in self.pair_chunks]

    # -- residuals ---------------------------------------------------------------------

    def _world(self, state: State, rows: slice | np.ndarray) -> np.ndarray:
        v = self.vi[rows]
        if self.points_only:
            return state.view_t[v]
        return np.einsum("pij,pj->pi", state.view_r[v], self.local[rows]) + state.view_t[v]

    def _camera_points(self, state: State, rows: slice | np.ndarray, world: np.ndarray) -> np.ndarray:
        c = self.ci[rows]
        return np.einsum("pij,pj->pi", state.cam_r[c], world) + state.cam_t[c]

    def residuals(self, state: State) -> np.ndarray:
        rows = slice(None)
        cam_points = self._camera_points(state, rows, self._world(state, rows))
        return project_camera_points(cam_points, state.intr[self.ci], self.fisheye[self.ci]) - self.pixels

    def _anchor(self, state: State) -> tuple[float, np.ndarray] | None:
        """(residual, (2, 6) d residual / d pose of cameras i and j) of the scale anchor."""
        if self.anchor is None:
            return None
        i, j, distance, weight = self.anchor
        centres = [-state.cam_r[k].T @ state.cam_t[k] for k in (i, j)]
        gap = centres[0] - centres[1]
        length = float(np.linalg.norm(gap))
        u = gap / max(length, 1e-300)
        rows = np.zeros((2, 6))
        for side, (k, sign) in enumerate(((i, 1.0), (j, -1.0))):
            r, t = state.cam_r[k], state.cam_t[k]
            # centre = -R^T t; with R <- exp([d]x) R: d centre = -R^T [t]x d - R^T dt.
            skew = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
            rows[side, :3] = sign * weight * (u @ (-r.T @ skew))
            rows[side, 3:] = sign * weight * (u @ -r.T)
        return weight * (length - distance), rows

    def cost(self, state: State, residuals: np.ndarray) -> float:
        s2 = self.loss_scale**2
        robust = 2.0 * s2 * (np.sqrt(1.0 + (residuals * self.inv_sigma) ** 2 / s2) - 1.0)
        total = 0.5 * float(np.sum(robust))
        anchor = self._anchor(state)
        if anchor is not None:
            total += 0.5 * anchor[0] ** 2
        return total

    # -- normal equations --------------------------------------------------------------

    def _normal_equations(self, state: State, residuals: np.ndarray):
        kc, kv = self.kc, self.kv
        u = np.zeros((self.n_cam, kc * kc))
        v = np.zeros((self.n_view, kv * kv))
        w = np.zeros((self.n_obs, kc * kv))
        g_c = np.zeros((self.n_cam, kc))
        g_v = np.zeros((self.n_view, kv))
        # IRLS weight of each pixel residual: rho' of the scaled residual, times the scale^2.
        scaled = residuals * self.inv_sigma
        weights = self.inv_sigma**2 / np.sqrt(1.0 + (scaled / self.loss_scale) ** 2)
        n_intr = kc - 6
        for k, rows in enumerate(self.chunks):
            c = self.ci[rows]
            world = self._world(state, rows)
            cam_points = self._camera_points(state, rows, world)
            _, d_point, d_intr = projection_jacobian(cam_points, state.intr[c], self.fisheye[c])
            m = d_point.shape[0]
            jc = np.empty((m, 2, kc))
            # d pixel / d rotation: d point = -[R X]x d, a row g of d_point gives (R X) x g.
            rotated = cam_points - state.cam_t[c]
            jc[:, :, :3] = np.cross(rotated[:, None, :], d_point)
            jc[:, :, 3:6] = d_point
            if n_intr:
                jc[:, :, 6:] = d_intr[:, :, :n_intr]
            jc *= self.cam_free[c][:, None, :]
            through = d_point @ state.cam_r[c]  # d pixel / d world
            if self.points_only:
                jv = through
            else:
                jv = np.empty((m, 2, 6))
                board = world - state.view_t[self.vi[rows]]
                jv[:, :, :3] = np.cross(board[:, None, :], through)
                jv[:, :, 3:] = through
            jv *= self.view_free[self.vi[rows]][:, None, None]
            wt = weights[rows]
            e = wt * residuals[rows]
            wjc, wjv = jc * wt[:, :, None], jv * wt[:, :, None]
            # Batched matmul over the corners' two rows (4x faster than einsum here).
            jc_t, jv_t = np.swapaxes(jc, 1, 2), np.swapaxes(jv, 1, 2)
            u += self.to_cam[k] @ (jc_t @ wjc).reshape(m, -1)
            v += self.to_view[k] @ (jv_t @ wjv).reshape(m, -1)
            w += self.to_obs[k] @ (np.swapaxes(wjc, 1, 2) @ jv).reshape(m, -1)
            g_c += self.to_cam[k] @ (jc_t @ e[:, :, None])[:, :, 0]
            g_v += self.to_view[k] @ (jv_t @ e[:, :, None])[:, :, 0]
        return (
            u.reshape(self.n_cam, kc, kc),
            v.reshape(self.n_view, kv, kv),
            w.reshape(self.n_obs, kc, kv),
            g_c,
            g_v,
        )

    def _step(self, equations, anchor, damping: float):
        """(camera step (C, Kc), view step (V, Kv)) at ``damping``; None if not positive definite."""
        u, v, w, g_c, g_v = equations
        kc, kv, n_cam = self.kc, self.kv, self.n_cam
        u = u.copy()
        g_c = g_c.copy()
        if anchor is not None:
            residual, rows = anchor
            i, j = self.anchor[:2]
            for side, k in enumerate((i, j)):
                u[k, :6, :6] += np.outer(rows[side], rows[side])
                g_c[k, :6] += rows[side] * residual
        idx_c, idx_v = np.arange(kc), np.arange(kv)
        u[:, idx_c, idx_c] += damping * np.maximum(u[:, idx_c, idx_c], _DIAGONAL_FLOOR)
        v = v.copy()
        v[:, idx_v, idx_v] += damping * np.maximum(v[:, idx_v, idx_v], _DIAGONAL_FLOOR)
        v[~self.view_free] = np.eye(kv)
        try:
            v_inv = np.linalg.inv(v)
        except np.linalg.LinAlgError:
            return None
        y = w @ v_inv[self.obs_view]  # W V^-1 per observation
        blocks = np.zeros((n_cam * n_cam, kc * kc))
        for k, pairs in enumerate(self.pair_chunks):
            a, b = self.pair_a[pairs], self.pair_b[pairs]
            product = y[a] @ np.swapaxes(w[b], 1, 2)
            blocks += self.pair_to_block[k] @ product.reshape(a.size, -1)
        blocks = blocks.reshape(n_cam, n_cam, kc, kc)
        upper = np.triu(np.ones((n_cam, n_cam), bool), 1)
        blocks[upper.T] = np.swapaxes(blocks.transpose(1, 0, 2, 3)[upper.T], 1, 2)
        schur = -blocks
        schur[np.arange(n_cam), np.arange(n_cam)] += u
        if anchor is not None:
            i, j = self.anchor[:2]
            cross = np.outer(anchor[1][0], anchor[1][1])
            schur[i, j, :6, :6] += cross
            schur[j, i, :6, :6] += cross.T
        dense = schur.transpose(0, 2, 1, 3).reshape(n_cam * kc, n_cam * kc)
        rhs = -g_c + (self.obs_to_cam @ np.einsum("oij,oj->oi", y, g_v[self.obs_view]))
        step_c = np.zeros(n_cam * kc)
        free = self.free_columns
        if free.size:
            try:
                factor = scipy.linalg.cho_factor(dense[np.ix_(free, free)], check_finite=False)
            except np.linalg.LinAlgError:
                return None
            step_c[free] = scipy.linalg.cho_solve(factor, rhs.ravel()[free], check_finite=False)
        step_c = step_c.reshape(n_cam, kc)
        back = self.obs_to_view @ np.einsum("oji,oj->oi", w, step_c[self.obs_cam])
        step_v = np.einsum("vij,vj->vi", v_inv, -g_v - back)
        step_v[~self.view_free] = 0.0
        if not (np.all(np.isfinite(step_c)) and np.all(np.isfinite(step_v))):
            return None
        return step_c, step_v

    def _apply(self, state: State, step_c: np.ndarray, step_v: np.ndarray) -> State:
        cam_r = rotations(step_c[:, :3]) @ state.cam_r
        intr = state.intr.copy()
        intr[:, : self.kc - 6] += step_c[:, 6:]
        if self.points_only:
            view_r, view_t = state.view_r, state.view_t + step_v
        else:
            view_r = rotations(step_v[:, :3]) @ state.view_r
            view_t = state.view_t + step_v[:, 3:]
        return State(cam_r, state.cam_t + step_c[:, 3:6], intr, view_r, view_t)

    def solve(self, state: State, max_evaluations: int) -> Outcome:
        residuals = self.residuals(state)
        cost = self.cost(state, residuals)
        damping = _INITIAL_DAMPING
        evaluations = 0
        converged = False
        while evaluations < max_evaluations and not converged:
            equations = self._normal_equations(state, residuals)
            anchor = self._anchor(state)
            accepted = False
            while damping <= _MAX_DAMPING and evaluations < max_evaluations:
                step = self._step(equations, anchor, damping)
                if step is None:
                    damping *= _DAMPING_UP
                    continue
                trial = self._apply(state, *step)
                trial_residuals = self.residuals(trial)
                trial_cost = self.cost(trial, trial_residuals)
                evaluations += 1
                if np.isfinite(trial_cost) and trial_cost <= cost:
                    accepted = True
                    break
                damping *= _DAMPING_UP
            if not accepted:
                # No damping lowers the cost any more: a minimum (or out of evaluations).
                converged = damping > _MAX_DAMPING
                break
            decrease = cost - trial_cost
            state, residuals, cost = trial, trial_residuals, trial_cost
            damping = max(damping * _DAMPING_DOWN, 1e-12)
            converged = decrease <= _COST_TOLERANCE * max(cost, 1e-300)
        return Outcome(state, residuals, evaluations, converged)
