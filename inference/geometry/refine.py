"""Refinement of a triangulated 3D pose sequence: reprojection + limb lengths + smoothness.

The paper's objective (Bala et al. 2020, see :mod:`inference.geometry.refine_problem`)
solved over a whole sequence at once, starting from the per-frame RANSAC triangulation.
Limb lengths are the median over time along the kinematic tree, first of the initial
estimate, then re-estimated from the refined one (``limb_rounds`` solves in all).

Missing data: a NaN 2D point is no observation. A landmark seen (triangulated, or in at
least two views) at frames on both sides of a gap of at most ``max_gap_frames`` frames
is filled through the gap by the limb and smoothness terms; outside such spans (before
its first and after its last sighting, or in a longer gap) it is NaN in the result.
The causal, fixed-lag variant is :class:`inference.geometry.causal_refine.CausalRefiner`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from inference.geometry.limbs import median_limb_lengths
from inference.geometry.packed_cameras import pack_camera_array
from inference.geometry.refine_problem import (
    DEFAULT_WEIGHTS,
    MAX_PREFIX_FRAMES,
    RefinementWeights,
    RobustLoss,
    SequenceProblem,
    frame_evidence,
    observation_weights,
)
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE, Skeleton
from inference.geometry.swaps import apply_swaps

__all__ = [
    "DEFAULT_MAX_GAP_FRAMES",
    "RefinedSequence",
    "RefinementWeights",
    "RobustLoss",
    "refine_sequence",
]

logger = logging.getLogger(__name__)

DEFAULT_MAX_GAP_FRAMES = 30  # 1 s at 30 Hz
DEFAULT_LIMB_ROUNDS = 2
DEFAULT_MAX_ITERATIONS = 20
# Long recordings are solved in chunks (memory stays bounded: a 4 h session at 62 views
# would not fit whole); each chunk joins its predecessor's last two frames through the
# smoothness term and looks CHUNK_LOOKAHEAD_FRAMES frames beyond its end.
DEFAULT_CHUNK_FRAMES = 600
CHUNK_LOOKAHEAD_FRAMES = 15


@dataclass(frozen=True)
class RefinedSequence:
    """The refined sequence; NaN where a landmark could not be supported (module doc)."""

    points3d: np.ndarray  # (F, J, 3) metres, studio frame
    reprojection_error: np.ndarray  # (F, J) mean distorted-pixel error over the views used
    limb_lengths: np.ndarray  # (E,) metres, skeleton edge order
    n_views: np.ndarray  # (F, J) views that carried weight in the solve


# -- input checks (shared with the causal refiner) -------------------------------------


def check_points2d(
    points2d: Any, n_views: int, n_landmarks: int, *, single_frame: bool = False
) -> np.ndarray:
    """(F, V, J, 2) float array — (V, J, 2) with ``single_frame`` — or ValueError naming
    the shape found and the one expected."""
    points2d = np.asarray(points2d, dtype=np.float64)
    layout, ndim = ("(V, J, 2)", 3) if single_frame else ("(F, V, J, 2)", 4)
    if points2d.ndim != ndim or points2d.shape[-1] != 2:
        raise ValueError(f"points2d must have shape {layout}, got {points2d.shape}")
    if points2d.shape[-3] != n_views:
        raise ValueError(f"points2d has {points2d.shape[-3]} views, the rig has {n_views} cameras")
    if points2d.shape[-2] != n_landmarks:
        raise ValueError(f"points2d has {points2d.shape[-2]} landmarks, the skeleton has {n_landmarks}")
    return points2d


def check_confidence(confidence: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """Confidence of the same (F, V, J) shape as the observations, >= 0 (NaN = missing)."""
    if confidence is None:
        return None
    confidence = np.asarray(confidence, dtype=np.float64)
    if confidence.shape != shape:
        raise ValueError(f"confidence must have shape {shape}, got {confidence.shape}")
    if np.any(confidence < 0):
        raise ValueError(f"confidence must be >= 0 (NaN = missing), got a minimum of {np.nanmin(confidence):g}")
    return confidence


def check_inliers(inliers: Any, shape: tuple[int, ...], what: str) -> np.ndarray | None:
    """A per-view bool mask (inliers, swaps) of ``shape``, or None; ``what`` names it."""
    if inliers is None:
        return None
    inliers = np.asarray(inliers)
    if inliers.shape != shape or inliers.dtype != np.bool_:
        raise ValueError(f"{what} must be a bool array of shape {shape}, got {inliers.dtype} {inliers.shape}")
    return inliers


def check_camera_names(initial: Any, rig: Rig) -> None:
    """The cameras ``initial`` was triangulated from (if it says) must be the rig's."""
    names = getattr(initial, "camera_names", None)
    if names is not None and tuple(names) != tuple(rig.names):
        raise ValueError(
            f"initial was triangulated from cameras {', '.join(names)}; the rig has {', '.join(rig.names)}"
        )


def relabel_as_fitted(
    swapped: np.ndarray | None,
    points2d: np.ndarray,
    confidence: np.ndarray | None,
    skeleton: Skeleton | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Raw detections (and confidence) with the left/right labels exchanged where the
    triangulation's ``swapped`` mask says, so that they match its inlier masks.

    ``skeleton`` is the one whose pairs the triangulation resolved (its result's
    ``skeleton``)."""
    if swapped is None or not swapped.any():
        return points2d, confidence
    relabelled = apply_swaps(points2d, swapped, skeleton)
    return relabelled, None if confidence is None else apply_swaps(confidence, swapped, skeleton)


# -- helpers ---------------------------------------------------------------------------


def fill_over_time(points3d: np.ndarray) -> np.ndarray:
    """(F, J, 3) with NaN -> finite: each landmark linearly interpolated over time (held
    constant beyond its first and last sighting); a landmark never seen takes the frame's
    centroid of the others. Needs at least one finite landmark somewhere."""
    n_frames, n_landmarks, _ = points3d.shape
    seen = np.isfinite(points3d).all(axis=-1)
    out = np.empty_like(points3d)
    frames = np.arange(n_frames)
    for j in range(n_landmarks):
        known = frames[seen[:, j]]
        for axis in range(3):
            out[:, j, axis] = np.interp(frames, known, points3d[known, j, axis]) if known.size else np.nan
    never = ~seen.any(axis=0)
    if never.any():
        out[:, never] = np.nanmean(out[:, ~never], axis=1, keepdims=True)
    return out


def supported_mask(observed: np.ndarray, max_gap_frames: int) -> np.ndarray:
    """(F, J) sightings -> (F, J) frames inside a span of sightings with gaps <= max_gap_frames."""
    n_frames = observed.shape[0]
    frames = np.arange(n_frames)[:, None]
    last = np.maximum.accumulate(np.where(observed, frames, -1), axis=0)
    following = np.where(observed, frames, n_frames)[::-1]
    next_ = np.minimum.accumulate(following, axis=0)[::-1]
    return observed | ((last >= 0) & (next_ < n_frames) & (next_ - last - 1 <= max_gap_frames))


def reprojection_errors(
    rig: Rig, points3d: np.ndarray, points2d: np.ndarray, used: np.ndarray, chunk_frames: int = 600
) -> np.ndarray:
    """Mean distorted-pixel distance over the ``used`` views: (F, J, 3), (F, V, J, 2),
    (F, V, J) -> (F, J); NaN where no view is used or the point is NaN. Works through
    ``chunk_frames`` frames at a time to bound the temporaries."""
    out = np.empty(points3d.shape[:2])
    for first in range(0, points3d.shape[0], chunk_frames):
        span = slice(first, first + chunk_frames)
        projected = np.moveaxis(rig.project(points3d[span]), 0, 1)  # (f, V, J, 2)
        distance = np.where(used[span], np.linalg.norm(projected - points2d[span], axis=-1), 0.0)
        count = used[span].sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[span] = np.where(count > 0, distance.sum(axis=1) / count, np.nan)
    return out


# -- the offline refinement --------------------------------------------------------------


def _checked_inputs(
    points2d: Any, rig: Rig, initial: Any, confidence: Any, skeleton: Skeleton
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(points2d, initial points3d, confidence, inliers), checked; the observations
    relabelled as the triangulation fitted them where ``initial`` has ``swapped``."""
    if not isinstance(rig, Rig):
        raise TypeError(f"rig must be a Rig, got {type(rig).__name__}")
    if not hasattr(initial, "points3d"):
        raise TypeError(f"initial must have a points3d attribute (a TriangulationResult), got {type(initial).__name__}")
    n_landmarks = skeleton.n_landmarks
    points2d = check_points2d(points2d, len(rig), n_landmarks)
    n_frames = points2d.shape[0]
    if n_frames == 0:
        raise ValueError("points2d has no frames")
    start = np.asarray(initial.points3d, dtype=np.float64)
    if start.ndim != 3 or start.shape[1:] != (n_landmarks, 3):
        raise ValueError(f"initial.points3d must have shape (F, {n_landmarks}, 3), got {start.shape}")
    if start.shape[0] != n_frames:
        raise ValueError(f"initial has {start.shape[0]} frames, points2d has {n_frames}")
    observation_shape = points2d.shape[:3]
    confidence = check_confidence(confidence, observation_shape)
    inliers = check_inliers(getattr(initial, "inliers", None), observation_shape, "initial.inliers")
    swapped = check_inliers(getattr(initial, "swapped", None), observation_shape, "initial.swapped")
    check_camera_names(initial, rig)
    points2d, confidence = relabel_as_fitted(
        swapped, points2d, confidence, getattr(initial, "skeleton", None) or skeleton
    )
    return points2d, start, confidence, inliers


def refine_sequence(
    points2d: np.ndarray,
    rig: Rig,
    initial: Any,
    confidence: np.ndarray | None = None,
    *,
    weights: RefinementWeights = DEFAULT_WEIGHTS,
    skeleton: Skeleton = MACAQUE,
    max_gap_frames: int = DEFAULT_MAX_GAP_FRAMES,
    limb_rounds: int = DEFAULT_LIMB_ROUNDS,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
) -> RefinedSequence:
    """Refine a per-frame triangulation over the whole sequence.

    ``points2d`` (F, V, J, 2) distorted pixels, NaN = missing, and ``confidence``
    (F, V, J) >= 0 (weighs each observation): the raw detections, as given to
    ``triangulate``. ``initial`` is anything with ``points3d`` (F, J, 3) and optionally
    ``inliers`` (F, V, J) bool, ``swapped`` (F, V, J) bool and ``camera_names`` (which
    must be the rig's): a ``TriangulationResult``. Where ``swapped`` says triangulation
    exchanged a view's left/right labels, the detections and confidence are relabelled
    the same way here (its ``inliers`` refer to them relabelled), and the result's
    ``reprojection_error`` is measured against them so relabelled.
    ``limb_rounds`` solves alternate with re-estimating the limb lengths (over the whole
    sequence); each solve takes at most ``max_iterations`` Gauss-Newton steps over
    ``chunk_frames`` frames at a time.
    """
    for name, value, least in (
        ("max_gap_frames", max_gap_frames, 0),
        ("limb_rounds", limb_rounds, 1),
        ("max_iterations", max_iterations, 1),
        ("chunk_frames", chunk_frames, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    points2d, start, confidence, inliers = _checked_inputs(points2d, rig, initial, confidence, skeleton)
    n_frames, _, n_landmarks = points2d.shape[:3]

    weight = observation_weights(points2d, confidence, inliers, weights.outlier_weight)
    n_views = (weight > 0).sum(axis=1)
    triangulated = np.isfinite(start).all(axis=-1)
    supported = supported_mask(triangulated | (n_views >= 2), max_gap_frames)
    if not triangulated.any():
        logger.warning("refine_sequence: the initial estimate has no finite landmark; nothing to refine")
        return RefinedSequence(
            np.full((n_frames, n_landmarks, 3), np.nan),
            np.full((n_frames, n_landmarks), np.nan),
            np.full(len(skeleton.edges), np.nan),
            n_views,
        )

    cameras = pack_camera_array(rig)
    anchor = fill_over_time(start)
    limb_lengths = median_limb_lengths(start, skeleton)
    points = anchor
    for round_index in range(limb_rounds):
        solved = np.empty_like(points)
        for first in range(0, n_frames, chunk_frames):
            last = min(n_frames, first + chunk_frames)
            end = min(n_frames, last + CHUNK_LOOKAHEAD_FRAMES)
            span = slice(first, end)
            problem = SequenceProblem(
                rig,
                frame_evidence(cameras, points2d[span], weight[span]),
                skeleton,
                limb_lengths,
                anchor[span],
                weights,
                prefix=solved[max(0, first - MAX_PREFIX_FRAMES) : first] if first else None,
            )
            solved[first:last] = problem.solve(points[span], max_iterations)[: last - first]
        points = solved
        limb_lengths = median_limb_lengths(np.where(supported[..., None], points, np.nan), skeleton)
        logger.debug("refine_sequence round %d: limb lengths %s", round_index, np.round(limb_lengths, 4))

    refined = np.where(supported[..., None], points, np.nan)
    return RefinedSequence(
        points3d=refined,
        reprojection_error=reprojection_errors(rig, refined, points2d, weight > 0, chunk_frames),
        limb_lengths=median_limb_lengths(refined, skeleton),
        n_views=n_views,
    )
