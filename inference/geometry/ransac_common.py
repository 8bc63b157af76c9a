"""What both triangulation backends share: per-rig packed arrays and the hypothesis pairs.

Both backends (``ransac_numba`` and ``ransac_numpy``) run the same algorithm on the same
inputs, so they agree to rounding:

1. undistort every detection to normalised coordinates;
2. per landmark, take two-view hypotheses (the midpoint of the two undistorted rays) from
   the rig's fixed pair list (:func:`hypothesis_pairs`), skipping pairs with a missing
   view, until an adaptive budget is spent (``required_hypotheses``);
3. rank each hypothesis by its inlier count, then by MSAC cost (truncated squared
   angular residual, float32, weighted by confidence), keep the best;
4. local optimisation: inliers of the best hypothesis -> weighted linear least squares
   -> inliers -> least squares -> final inliers (fewer than max(2, min(min_inliers,
   views present)): NaN, not valid); ``mode="dlt"`` replaces 2-4 by the weighted least
   squares on every present view;
4b. the frame's evidence about each view: a view left out of 3 or more of the frame's
   landmarks that 3 or more views support is *suspect* in that frame. A landmark fitted
   on two views though three or more saw it is fitted again (steps 2-4) with MSAC's
   outlier term of every view that is not suspect raised by one truncated threshold²
   (``TRUSTED_VIEW_PENALTY``): of two pairs that each fit only themselves, the one that
   leaves out the suspect view wins (a detector glitch spoils several landmarks of a
   view at once). Kept if it still has enough inliers, else the first fit stands;
5. left/right swaps (:mod:`inference.geometry.swaps`): per symmetric pair and view, keep
   or exchange the labels, whichever fits the two fitted points better; where anything
   was exchanged, redo step 4 for both landmarks of the pair from their fitted points;
6. the reprojection errors, in distorted pixels: mean over the inlier views, and over
   every present view.

Modules: ``packed_cameras`` (the per-view camera array and the undistortion constants),
``lens_numba``/``lens_numpy`` (undistortion, projection), ``fit_numba`` (steps
2-4 per landmark), ``ransac_numba`` (the kernel over frames), ``ransac_numpy`` (all of
it vectorised over (frame, landmark) problems).

Detections more than ``IMAGE_MARGIN_FRACTION`` of the image size outside the image count
as missing. Inlier tests measure the reprojection error in the undistorted, normalised
image (an angle, so that one threshold means the same on every camera and rig); the
reported reprojection errors are measured in the image's own, distorted pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from inference.geometry.packed_cameras import COL_CENTER, COL_FOCAL, COL_R, pack_camera_array
from inference.geometry.rig import Rig

# Detections farther outside the image than this fraction of its size count as missing:
# the lens model is calibrated inside the image only, and outside it is not invertible.
IMAGE_MARGIN_FRACTION = 0.25

# Rows of the float32 scoring array (12 + 1, V): R row-major, t, focal squared.
ROW_FOCAL_SQ = 12
N_SCORING_ROWS = 13

# RANSAC constants, identical in both backends.
SUCCESS_PROBABILITY = 0.999  # adaptive budget: chance that one all-inlier pair was drawn
MIN_HYPOTHESES = 3
DEFAULT_MAX_HYPOTHESES = 40
# A two-view hypothesis whose rays meet at less than ~2 degrees is too ill-conditioned.
MIN_RAY_SIN_SQ = math.sin(math.radians(2.0)) ** 2
# Least-squares refit: reject a normal matrix whose determinant, relative to the cube of
# its mean eigenvalue, says the rays are (nearly) parallel: ~ sin^2 of the ray angle.
MIN_RELATIVE_DETERMINANT = 1e-7
LOCAL_OPTIMISATION_ROUNDS = 2
# Farther than this from the origin (metres), a two-view hypothesis is rays that barely meet.
MAX_HYPOTHESIS_NORM_M = 1.0e4
# Pairs whose rays to the rig's look-at point meet within this band count as well
# separated and are tried first.
WELL_SEPARATED_DEGREES = (35.0, 145.0)
PAIR_ORDER_SEED = 20200101
# The frame's evidence about each view (step 4b). A view rejected from
# SUSPECT_MIN_REJECTIONS or more of the frame's landmarks that FRAME_EVIDENCE_MIN_INLIERS
# or more views support is suspect in that frame (a detector glitch, an occluder, a second
# animal spoils several landmarks of one view at once). Where a landmark was fitted on two
# views though three or more saw it, its hypotheses are ranked again with leaving out a
# view that is not suspect made dearer by TRUSTED_VIEW_PENALTY (in units of the truncated
# squared threshold, added to MSAC's outlier term): of two pairs that each fit only
# themselves, the one that leaves out the suspect view wins
# (benchmarks/shift_variants_bench.py).
FRAME_EVIDENCE_MIN_INLIERS = 3
SUSPECT_MIN_REJECTIONS = 3
TRUSTED_VIEW_PENALTY = 1.0


@dataclass(frozen=True, eq=False)
class RigArrays:
    """Everything the kernels need about a rig (or an ordered subset of its cameras)."""

    cameras: np.ndarray  # (V, N_CAMERA_COLUMNS) float64
    columns: np.ndarray  # the same transposed, (N_CAMERA_COLUMNS, V): per-view loops vectorise
    scoring: np.ndarray  # (N_SCORING_ROWS, V) float32, structure of arrays
    pairs: np.ndarray  # (P, 2) int64, the order in which hypotheses are drawn
    names: tuple[str, ...]  # camera names, in view order

    @property
    def n_views(self) -> int:
        return int(self.cameras.shape[0])


def pack_cameras(rig: Rig, indices: np.ndarray) -> RigArrays:
    """Pack the cameras ``rig[indices]`` (in that order) for the kernels."""
    cams = [rig[int(i)] for i in indices]
    packed = pack_camera_array(cams)
    scoring = np.empty((N_SCORING_ROWS, len(cams)), dtype=np.float32)
    scoring[:12] = packed[:, :12].T
    scoring[ROW_FOCAL_SQ] = packed[:, COL_FOCAL] ** 2
    scoring.setflags(write=False)
    pairs = hypothesis_pairs(packed)
    pairs.setflags(write=False)
    columns = np.ascontiguousarray(packed.T)
    columns.setflags(write=False)
    return RigArrays(
        cameras=packed,
        columns=columns,
        scoring=np.ascontiguousarray(scoring),
        pairs=pairs,
        names=tuple(cam.name for cam in cams),
    )


def _look_at_point(centers: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Least-squares point nearest every optical axis (where the rig looks)."""
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    lhs = projectors.sum(axis=0)
    rhs = np.einsum("vij,vj->i", projectors, centers)
    if np.linalg.cond(lhs) > 1e8:  # all axes parallel: look one metre ahead of the mean
        return centers.mean(axis=0) + axes.mean(axis=0)
    return np.linalg.solve(lhs, rhs)


def hypothesis_pairs(cameras: np.ndarray) -> np.ndarray:
    """(P, 2) every view pair, well-separated ones first (shuffled), then the rest.

    "Well separated" means the rays from both centres to the rig's look-at point meet at
    35-145 degrees; the rest follow, best conditioned (closest to 90 degrees) first. The
    order is fixed per rig (seeded), so results are reproducible and both backends draw
    the same hypotheses.
    """
    n_views = cameras.shape[0]
    first, second = np.triu_indices(n_views, k=1)
    if first.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    centers = cameras[:, COL_CENTER : COL_CENTER + 3]
    axes = cameras[:, COL_R + 6 : COL_R + 9]  # third row of R: the optical axis in world
    target = _look_at_point(centers, axes)
    rays = target[None] - centers
    norms = np.linalg.norm(rays, axis=1, keepdims=True)
    rays = rays / np.where(norms > 0, norms, 1.0)
    cos_angle = np.abs(np.sum(rays[first] * rays[second], axis=1))
    low, high = WELL_SEPARATED_DEGREES
    well = cos_angle <= math.cos(math.radians(min(low, 180.0 - high)))
    rng = np.random.default_rng(PAIR_ORDER_SEED)
    good = rng.permutation(np.flatnonzero(well))
    rest = np.flatnonzero(~well)
    rest = rest[np.argsort(cos_angle[rest], kind="stable")]
    order = np.concatenate([good, rest])
    return np.stack([first[order], second[order]], axis=1).astype(np.int64)


def required_hypotheses(n_inliers: int, n_valid: int, max_hypotheses: int) -> int:
    """Adaptive RANSAC budget after a best hypothesis with ``n_inliers`` of ``n_valid``."""
    if n_valid <= 0:
        return max_hypotheses
    ratio = n_inliers / n_valid
    good_pair = ratio * ratio
    if good_pair >= 1.0:
        return MIN_HYPOTHESES
    if good_pair <= 0.0:
        return max_hypotheses
    needed = math.ceil(math.log(1.0 - SUCCESS_PROBABILITY) / math.log(1.0 - good_pair))
    return max(MIN_HYPOTHESES, min(max_hypotheses, needed))
