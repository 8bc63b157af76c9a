"""Robust multi-view triangulation of landmarks: the public API.

``triangulate(points2d, rig)`` fits one 3D point per (frame, landmark) to its 2D
detections in every view: two-view RANSAC hypotheses scored by MSAC with a reprojection
threshold in pixels, then a confidence-weighted linear (DLT) least-squares refit on the
inliers; left/right swaps of the skeleton's symmetric landmarks are resolved per view
before the final fit. The algorithm is described in :mod:`inference.geometry.ransac_common`;
a compiled numba kernel and a pure-NumPy path implement it identically
(``backend="auto" | "numba" | "numpy"``).

Missing detections are NaN (or confidence 0). A landmark with fewer than two usable
views, or without two views that agree, is NaN with ``valid`` False — never an error.
"""

from __future__ import annotations

import functools
import logging
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.geometry.ransac_common import DEFAULT_MAX_HYPOTHESES, RigArrays, pack_cameras
from inference.geometry.rig import Rig
from inference.geometry.swaps import apply_swaps, swap_pairs_for

logger = logging.getLogger(__name__)

# 2 px detector noise gives a 2D residual under ~6 px 99 % of the time; CPM detections
# are noisier, and outliers uniform in the image are hundreds of pixels off.
DEFAULT_THRESHOLD_PX = 10.0
BACKENDS = ("auto", "numba", "numpy")

# Per-rig packed arrays, keyed by the ordered camera selection (None = the whole rig), so
# that a live loop of single-frame calls does no per-call set-up.
_RIG_CACHE: weakref.WeakKeyDictionary[Rig, dict[tuple[str, ...] | None, RigArrays]] = (
    weakref.WeakKeyDictionary()
)
_NO_CONFIDENCE = np.ones((1, 1, 1))


@dataclass(frozen=True, eq=False)
class TriangulationResult:
    """Triangulated landmarks; leading axes ``...`` are the input's frames (or none).

    ``points3d`` (..., J, 3) metres, NaN where not ``valid``; ``n_inliers`` (..., J) views
    supporting each point; ``reprojection_error`` (..., J) mean distance in distorted
    pixels between the detections of the inlier views and the point's projection, NaN
    where not valid; ``inliers`` (..., V, J) which views support each point; ``valid``
    (..., J) at least two views agree; ``swapped`` (..., V, J) True on both landmarks of a
    symmetric pair whose labels were exchanged in that view (see :meth:`relabel`).
    ``inliers`` refers to the detections so relabelled; ``refine_sequence`` and
    ``CausalRefiner.push`` take the raw detections with the result and relabel them.
    """

    points3d: np.ndarray
    n_inliers: np.ndarray
    reprojection_error: np.ndarray
    inliers: np.ndarray
    valid: np.ndarray
    swapped: np.ndarray
    camera_names: tuple[str, ...]
    threshold_px: float

    def relabel(self, values: np.ndarray) -> np.ndarray:
        """Per-view input (points2d (..., V, J, 2), confidence (..., V, J)) as it was fitted,
        i.e. with the symmetric labels exchanged where ``swapped``."""
        return apply_swaps(values, self.swapped)


@functools.cache
def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        logger.warning("numba is not installed: triangulation runs the slower pure-NumPy path")
        return False
    return True


def _rig_arrays(rig: Rig, camera_names: Sequence[str] | None) -> RigArrays:
    per_rig = _RIG_CACHE.setdefault(rig, {})
    key = None if camera_names is None else tuple(camera_names)
    arrays = per_rig.get(key)
    if arrays is None:
        if key is None:
            indices = np.arange(len(rig))
        else:
            repeated = sorted({n for n in key if key.count(n) > 1})
            if repeated:
                raise ValueError(f"camera_names repeats {', '.join(map(repr, repeated))}")
            indices = rig.indices_of(key)
        arrays = pack_cameras(rig, indices)
        per_rig[key] = arrays
    return arrays


def _check_arguments(
    points2d: np.ndarray,
    rig: Rig,
    confidence: np.ndarray | None,
    threshold_px: float,
    camera_names: Sequence[str] | None,
    backend: str,
    max_hypotheses: int,
) -> None:
    if not isinstance(rig, Rig):
        raise TypeError(f"rig must be a Rig, got {type(rig).__name__}")
    if points2d.ndim not in (3, 4) or points2d.shape[-1] != 2:
        raise ValueError(
            f"points2d must have shape (F, V, J, 2) or (V, J, 2), got {points2d.shape}"
        )
    if isinstance(camera_names, str):
        raise ValueError(
            f"camera_names must be a sequence of camera names, got the string {camera_names!r}"
        )
    n_views = points2d.shape[-3]
    if camera_names is None:
        expected, what = len(rig), "the rig's cameras"
    else:
        expected, what = len(camera_names), "camera_names"
    if n_views != expected:
        raise ValueError(f"points2d has {n_views} views (axis -3), expected {expected} ({what})")
    if (
        isinstance(threshold_px, bool)
        or not isinstance(threshold_px, int | float | np.number)
        or not (math.isfinite(threshold_px) and threshold_px > 0)
    ):
        raise ValueError(f"threshold_px must be a finite number > 0, got {threshold_px!r}")
    if backend not in BACKENDS:
        raise ValueError(
            f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}"
        )
    if (
        isinstance(max_hypotheses, bool)
        or not isinstance(max_hypotheses, int | np.integer)
        or max_hypotheses < 1
    ):
        raise ValueError(f"max_hypotheses must be an integer >= 1, got {max_hypotheses!r}")
    if confidence is not None:
        if confidence.shape != points2d.shape[:-1]:
            raise ValueError(
                f"confidence must have shape {points2d.shape[:-1]} (points2d without its last "
                f"axis), got {confidence.shape}"
            )
        negative = confidence < 0
        if negative.any():
            where = tuple(int(i) for i in np.argwhere(negative)[0])
            raise ValueError(
                f"confidence must be >= 0 (NaN or 0 = missing), got {confidence[where]} at index {where}"
            )


def triangulate(
    points2d: np.ndarray,
    rig: Rig,
    confidence: np.ndarray | None = None,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    camera_names: Sequence[str] | None = None,
    *,
    swap_symmetric: bool | None = None,
    backend: str = "auto",
    max_hypotheses: int = DEFAULT_MAX_HYPOTHESES,
) -> TriangulationResult:
    """Triangulate (F, V, J, 2) or (V, J, 2) distorted pixel detections (NaN = missing).

    ``confidence`` (F, V, J) or (V, J) weights each detection (0 or NaN = missing);
    ``threshold_px`` is the RANSAC inlier threshold on the reprojection error;
    ``camera_names`` (V) names the rig camera of each view, in the order of the view axis
    (default: the rig's own order, all of its cameras); ``swap_symmetric`` resolves
    left/right swaps of the MACAQUE skeleton's symmetric pairs (None: when J = 13);
    ``backend`` picks the compiled kernel or the pure-NumPy path ("auto": numba when
    installed); ``max_hypotheses`` caps the two-view hypotheses drawn per landmark.

    Returns a :class:`TriangulationResult` whose arrays have the input's shape without
    the view axis (``points3d`` (F, J, 3), ``n_inliers`` and ``reprojection_error``
    (F, J)), plus the per-view ``inliers`` and ``swapped`` masks (F, V, J).
    """
    points2d = np.asarray(points2d, dtype=np.float64)
    if confidence is not None:
        confidence = np.asarray(confidence, dtype=np.float64)
    _check_arguments(points2d, rig, confidence, threshold_px, camera_names, backend, max_hypotheses)
    arrays = _rig_arrays(rig, camera_names)
    single = points2d.ndim == 3
    if single:
        points2d = points2d[None]
        confidence = None if confidence is None else confidence[None]
    n_frames, n_views, n_joints = points2d.shape[:3]
    swap_pairs = swap_pairs_for(n_joints, swap_symmetric)
    out_points = np.empty((n_frames, n_joints, 3))
    out_inliers = np.zeros((n_frames, n_views, n_joints), dtype=bool)
    out_n_inliers = np.zeros((n_frames, n_joints), dtype=np.int64)
    out_error = np.empty((n_frames, n_joints))
    out_swapped = np.zeros((n_frames, n_views, n_joints), dtype=bool)
    outputs = (out_points, out_inliers, out_n_inliers, out_error, out_swapped)
    if backend == "numba" or (backend == "auto" and _numba_available()):
        from inference.geometry.ransac_numba import triangulate_frames

        triangulate_frames(
            np.ascontiguousarray(points2d),
            _NO_CONFIDENCE if confidence is None else np.ascontiguousarray(confidence),
            confidence is not None,
            arrays.cameras,
            arrays.columns,
            arrays.scoring,
            arrays.pairs,
            float(threshold_px),
            int(max_hypotheses),
            swap_pairs,
            *outputs,
        )
    else:
        from inference.geometry.ransac_numpy import triangulate_frames as triangulate_numpy

        triangulate_numpy(
            points2d,
            confidence,
            arrays,
            float(threshold_px),
            int(max_hypotheses),
            swap_pairs,
            *outputs,
        )
    if single:
        outputs = tuple(a[0] for a in outputs)
    points, inliers, n_inliers, error, swapped = outputs
    return TriangulationResult(
        points3d=points,
        n_inliers=n_inliers,
        reprojection_error=error,
        inliers=inliers,
        valid=n_inliers >= 2,
        swapped=swapped,
        camera_names=arrays.names,
        threshold_px=float(threshold_px),
    )
