"""The sparse least-squares problem behind sequence refinement (offline and causal).

Unknowns: every landmark position of a window of F frames, ``X`` (F, J, 3), metres. The
objective (Bala et al. 2020) sums, over the window:

- reprojection: for each 2D observation (frame, view, landmark) that carries weight,
  ``sqrt(w) * A (pi(R X + t) - x_obs)``, in pixels; ``x_obs`` is the observation in
  undistorted normalised coordinates and ``A`` the 2x2 Jacobian of the lens model
  (normalised -> distorted pixels) at the observation, so the residual is the distorted
  pixel error to first order while the projection stays a plain pinhole (vectorised
  over every view at once). A robust loss acts on these residuals only;
- limbs, along the kinematic tree: ``(|X_child - X_parent| - L_e) / limb_sigma_m``;
- temporal smoothness: the second difference ``(X[f+1] - 2 X[f] + X[f-1]) /
  smoothness_sigma_m`` (an acceleration prior: smooth motion costs nothing, jitter
  does), which also carries a landmark through frames where it was not seen;
- a weak anchor to the starting estimate ``(X - X0) / anchor_sigma_m`` that only keeps
  otherwise unconstrained directions (a landmark seen in one view) well posed.

The causal refiner passes up to two already-final frames as a fixed ``prefix`` so that
the smoothness term runs on across the window's start.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from inference.geometry.gauss_newton import solve_robust_least_squares
from inference.geometry.lens_numpy import pixel_jacobian, undistort
from inference.geometry.limbs import edge_arrays
from inference.geometry.rig import Rig
from inference.geometry.skeleton import Skeleton

# Keep depth positive inside the solver so a wild trial step never divides by zero.
_MIN_DEPTH_M = 1e-3
MAX_PREFIX_FRAMES = 2


class RobustLoss(enum.Enum):
    """Loss on the reprojection residuals (scale: ``reprojection_scale_px``)."""

    LINEAR = "linear"  # plain least squares
    SOFT_L1 = "soft_l1"  # quadratic near zero, linear in the tails
    CAUCHY = "cauchy"  # redescending: a gross outlier pulls with almost no force


@dataclass(frozen=True)
class RefinementWeights:
    """How much each term of the objective counts, as the tolerances it allows."""

    reprojection_scale_px: float = 4.0
    loss: RobustLoss = RobustLoss.CAUCHY
    limb_sigma_m: float = 0.001
    # Tolerated second difference per frame: 3 mm is ~2.7 m/s^2 at 30 Hz; larger
    # accelerations (a jump) still pass where many views agree on them.
    smoothness_sigma_m: float = 0.003
    anchor_sigma_m: float = 1.0
    # Weight of a view that RANSAC rejected for a landmark (0 ignores it).
    outlier_weight: float = 0.0

    def __post_init__(self) -> None:
        for name in ("reprojection_scale_px", "limb_sigma_m", "smoothness_sigma_m", "anchor_sigma_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.loss, RobustLoss):
            raise ValueError(f"loss must be a RobustLoss, got {self.loss!r}")
        if not (isinstance(self.outlier_weight, int | float) and 0.0 <= self.outlier_weight <= 1.0):
            raise ValueError(f"outlier_weight must be in [0, 1], got {self.outlier_weight!r}")


DEFAULT_WEIGHTS = RefinementWeights()


@dataclass(frozen=True)
class FrameEvidence:
    """The 2D evidence of F frames, ready for the solver (views on axis 1)."""

    normalised: np.ndarray  # (F, V, J, 2) undistorted normalised coordinates
    lens: np.ndarray  # (F, V, J, 2, 2) d(px)/d(normalised) at each observation
    weight: np.ndarray  # (F, V, J) >= 0; 0 where missing or ignored

    @property
    def n_views(self) -> np.ndarray:
        """(F, J) number of views that carry weight."""
        return (self.weight > 0).sum(axis=1)


def observation_weights(
    points2d: np.ndarray,
    confidence: np.ndarray | None,
    inliers: np.ndarray | None,
    outlier_weight: float,
) -> np.ndarray:
    """(F, V, J) weight of each (F, V, J, 2) distorted-pixel observation (shapes checked).

    A view counts with its confidence (1 without one); a view that RANSAC rejected counts
    ``outlier_weight`` times as much, except where RANSAC kept no view of a landmark at
    all: there every view counts and the robust loss sorts them out. Missing is 0.
    """
    finite = np.isfinite(points2d).all(axis=-1)
    weight = np.ones(finite.shape) if confidence is None else np.nan_to_num(confidence, nan=0.0)
    if inliers is not None:
        any_inlier = inliers.any(axis=1, keepdims=True)
        weight = weight * np.where(inliers | ~any_inlier, 1.0, outlier_weight)
    return np.where(finite, weight, 0.0)


def frame_evidence(cameras: np.ndarray, points2d: np.ndarray, weight: np.ndarray) -> FrameEvidence:
    """The solver's view of (F, V, J, 2) observations with their (F, V, J) weights.

    ``cameras`` is the rig's packed camera array
    (:func:`inference.geometry.packed_cameras.pack_camera_array`).
    """
    finite = np.isfinite(points2d).all(axis=-1)
    # The lens maths takes views on the last axis: (F, V, J) -> (F, J, V) and back.
    u, v = (np.moveaxis(points2d[..., i], 1, -1) for i in range(2))
    x, y = undistort(cameras, u, v)
    normalised = np.moveaxis(np.stack([x, y], axis=-1), 2, 1)
    lens = np.moveaxis(pixel_jacobian(cameras, x, y), 2, 1)
    lens = np.where(finite[..., None, None], lens, 0.0)
    return FrameEvidence(np.where(finite[..., None], normalised, 0.0), lens, weight)


def _robust(loss: RobustLoss, scale: float, z: np.ndarray) -> np.ndarray:
    """(3, m) rho, rho', rho'' of the loss at squared residuals z (scipy's convention)."""
    c2 = scale * scale
    u = 1.0 + z / c2
    if loss is RobustLoss.CAUCHY:
        return np.stack([c2 * np.log(u), 1.0 / u, -1.0 / (c2 * u * u)])
    if loss is RobustLoss.SOFT_L1:
        root = np.sqrt(u)
        return np.stack([2.0 * c2 * (root - 1.0), 1.0 / root, -0.5 / (c2 * u * root)])
    return np.stack([z, np.ones_like(z), np.zeros_like(z)])


class SequenceProblem:
    """Residuals and sparse Jacobian of the objective for one window (see module doc)."""

    def __init__(
        self,
        rig: Rig,
        evidence: FrameEvidence,
        skeleton: Skeleton,
        limb_lengths: np.ndarray,
        anchor: np.ndarray,
        weights: RefinementWeights,
        prefix: np.ndarray | None = None,
    ) -> None:
        n_frames, _, n_landmarks = evidence.weight.shape
        self.shape = (n_frames, n_landmarks, 3)
        self._weights = weights
        self._anchor = anchor.reshape(-1)

        def point(f: np.ndarray, j: np.ndarray) -> np.ndarray:
            return (f * n_landmarks + j) * 3  # first column of X[f, j]

        # Reprojection: one entry per observation that carries weight.
        f_o, v_o, j_o = np.nonzero(evidence.weight > 0)
        self._obs_col = point(f_o, j_o)
        # Index of each observation in the (points, views) grid of camera coordinates.
        self._obs_grid = (f_o * n_landmarks + j_o) * len(rig) + v_o
        self._obs_rotation = rig.extrinsics[v_o, :, :3]
        # World -> every camera in one product: points (P, 3) @ (3, 3V) + (3V,).
        self._all_rotations = np.moveaxis(rig.extrinsics[:, :, :3], 2, 0).reshape(3, -1)
        self._all_translations = rig.extrinsics[:, :, 3].reshape(-1)
        self._obs_target = evidence.normalised[f_o, v_o, j_o]
        self._obs_metric = np.sqrt(evidence.weight[f_o, v_o, j_o])[:, None, None] * evidence.lens[f_o, v_o, j_o]
        # metric @ (first two rows of R): the constant part of the projection Jacobian.
        self._obs_metric_r01 = np.matmul(self._obs_metric, self._obs_rotation[:, :2, :])
        self.n_reprojection = 2 * f_o.size

        # Limbs with a known length, in every frame.
        parents, children = edge_arrays(skeleton)
        known = np.isfinite(limb_lengths)
        frames = np.repeat(np.arange(n_frames), int(known.sum()))
        self._limb_parent_col = point(frames, np.tile(parents[known], n_frames))
        self._limb_child_col = point(frames, np.tile(children[known], n_frames))
        self._limb_length = np.tile(limb_lengths[known], n_frames)

        # Smoothness: second differences over prefix + window, skipping all-prefix triples.
        self._prefix = np.zeros((0, n_landmarks, 3)) if prefix is None else prefix
        n_prefix = self._prefix.shape[0]
        centres = np.arange(max(1, n_prefix), n_prefix + n_frames - 1)
        self._centres = centres

        self._build_structure(n_prefix)

    # -- structure ------------------------------------------------------------------------

    def _build_structure(self, n_prefix: int) -> None:
        n_frames, n_landmarks, _ = self.shape
        n_params = n_frames * n_landmarks * 3
        xyz = np.arange(3)
        rows, cols = [], []
        # Reprojection: rows 2n, 2n+1 each touch the 3 coordinates of their point.
        n_obs = self.n_reprojection // 2
        rows.append(np.repeat(np.arange(2 * n_obs), 3))
        cols.append((self._obs_col[:, None, None] + xyz[None, None, :]).repeat(2, axis=1).reshape(-1))
        row0 = 2 * n_obs
        # Limbs: one row per (frame, limb), 3 child then 3 parent columns.
        n_limb = self._limb_length.size
        rows.append(row0 + np.repeat(np.arange(n_limb), 6))
        cols.append(
            np.concatenate([self._limb_child_col[:, None] + xyz, self._limb_parent_col[:, None] + xyz], axis=1).reshape(-1)
        )
        row0 += n_limb
        # Smoothness: one row per (centre, landmark, axis), columns at t-1, t, t+1 (window only).
        n_centres = self._centres.size
        offsets = np.array([-1, 0, 1])
        frame_of = self._centres[:, None] - n_prefix + offsets  # (C, 3) window frame or < 0
        row_ids = np.arange(n_centres * n_landmarks * 3).reshape(n_centres, n_landmarks, 3)
        col_ids = (frame_of[:, None, None, :] * n_landmarks + np.arange(n_landmarks)[None, :, None, None]) * 3 + xyz[
            None, None, :, None
        ]
        in_window = np.broadcast_to(frame_of[:, None, None, :] >= 0, col_ids.shape)
        coefficient = np.broadcast_to(np.array([1.0, -2.0, 1.0]), col_ids.shape)
        rows.append(row0 + np.broadcast_to(row_ids[..., None], col_ids.shape)[in_window])
        cols.append(col_ids[in_window])
        self._smooth_values = coefficient[in_window] / self._weights.smoothness_sigma_m
        row0 += n_centres * n_landmarks * 3
        # Anchor: the identity.
        rows.append(row0 + np.arange(n_params))
        cols.append(np.arange(n_params))
        self.n_residuals = row0 + n_params
        rows_all, cols_all = np.concatenate(rows), np.concatenate(cols)
        # Fix the CSR layout once; each Jacobian only refills its data in that order.
        order = sparse.csr_matrix(
            (np.arange(1, rows_all.size + 1, dtype=np.float64), (rows_all, cols_all)),
            shape=(self.n_residuals, n_params),
        )
        self._csr_order = order.data.astype(np.intp) - 1
        self._csr_indices, self._csr_indptr = order.indices, order.indptr
        self._n_params = n_params

    # -- evaluation -----------------------------------------------------------------------

    def _camera_points(self, x: np.ndarray) -> np.ndarray:
        grid = x.reshape(-1, 3) @ self._all_rotations + self._all_translations  # (P, 3V)
        cam = grid.reshape(-1, 3)[self._obs_grid]
        cam[:, 2] = np.maximum(cam[:, 2], _MIN_DEPTH_M)
        return cam

    def _limb_vectors(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xyz = np.arange(3)
        vectors = x[self._limb_child_col[:, None] + xyz] - x[self._limb_parent_col[:, None] + xyz]
        return vectors, np.linalg.norm(vectors, axis=1)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        w = self._weights
        cam = self._camera_points(x)
        offset = cam[:, :2] / cam[:, 2:] - self._obs_target
        reprojection = (self._obs_metric * offset[:, None, :]).sum(axis=2)
        _, lengths = self._limb_vectors(x)
        limbs = (lengths - self._limb_length) / w.limb_sigma_m
        stacked = np.concatenate([self._prefix, x.reshape(self.shape)])
        c = self._centres
        smooth = (stacked[c + 1] - 2.0 * stacked[c] + stacked[c - 1]) / w.smoothness_sigma_m
        anchor = (x - self._anchor) / w.anchor_sigma_m
        return np.concatenate([reprojection.reshape(-1), limbs, smooth.reshape(-1), anchor])

    def jacobian(self, x: np.ndarray) -> sparse.csr_matrix:
        w = self._weights
        cam = self._camera_points(x)
        inv_z = 1.0 / cam[:, 2]
        projected = cam[:, :2] * inv_z[:, None]
        # d(pi)/d(cam) = [[1, 0, -x], [0, 1, -y]] / z, so metric @ d(pi) @ R =
        # (metric @ R[:2] - (metric @ (x, y)) R[2]) / z.
        metric_xy = (self._obs_metric * projected[:, None, :]).sum(axis=2)
        reprojection = self._obs_metric_r01 - metric_xy[:, :, None] * self._obs_rotation[:, None, 2, :]
        reprojection *= inv_z[:, None, None]
        vectors, lengths = self._limb_vectors(x)
        unit = vectors / np.maximum(lengths, 1e-9)[:, None] / w.limb_sigma_m
        limbs = np.concatenate([unit, -unit], axis=1)
        anchor = np.full(self._n_params, 1.0 / w.anchor_sigma_m)
        values = np.concatenate([reprojection.reshape(-1), limbs.reshape(-1), self._smooth_values, anchor])
        return sparse.csr_matrix(
            (values[self._csr_order], self._csr_indices, self._csr_indptr),
            shape=(self.n_residuals, self._n_params),
        )

    def loss(self, z: np.ndarray) -> np.ndarray:
        """Robust loss on the reprojection rows, plain squares elsewhere."""
        w = self._weights
        out = _robust(RobustLoss.LINEAR, 1.0, z)
        n = self.n_reprojection
        out[:, :n] = _robust(w.loss, w.reprojection_scale_px, z[:n])
        return out

    def solve(self, start: np.ndarray, max_iterations: int) -> np.ndarray:
        """(F, J, 3) starting positions (finite) -> (F, J, 3) the minimiser found."""
        report = solve_robust_least_squares(
            self.residuals, self.jacobian, self.loss, start.reshape(-1), max_iterations=max_iterations
        )
        return report.x.reshape(self.shape)
