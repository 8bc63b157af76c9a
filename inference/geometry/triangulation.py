"""Robust multi-view triangulation of landmarks: the public API.

``triangulate(points2d, rig)`` fits one 3D point per (frame, landmark) to its 2D
detections in every view. ``mode="robust"`` (the default): two-view RANSAC hypotheses
ranked by how many views agree with them (within an angular threshold, ``threshold_mrad``)
and then by MSAC cost, a confidence-weighted linear (DLT) least-squares refit on the
inliers, and at least ``min_inliers`` agreeing views where that many are present; a
two-view fit of a landmark that more views saw is ranked again with the frame's evidence
about each view (a view left out of several of the frame's other landmarks is the one to
leave out). ``mode="dlt"``: the same weighted least squares on every present view, no rejection.
Left/right swaps of the ``skeleton``'s symmetric landmarks are resolved per view before
the final fit. The algorithm is described in :mod:`inference.geometry.ransac_common`; a
compiled numba kernel and a pure-NumPy path implement it identically
(``backend="auto" | "numba" | "numpy"``). A long-running process calls :func:`warm_up`
at start so that its first frame does not wait for the compiler.

Missing detections are NaN (or confidence 0). A landmark with fewer than two usable
views, or without enough views that agree, is NaN with ``valid`` False — never an error.
"""

from __future__ import annotations

import functools
import logging
import math
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.geometry.ransac_common import DEFAULT_MAX_HYPOTHESES, RigArrays, pack_cameras
from inference.geometry.rig import Rig
from inference.geometry.skeleton import Skeleton
from inference.geometry.swaps import apply_swaps, swap_pairs_for

logger = logging.getLogger(__name__)

# The inlier threshold is an angle: milliradians, i.e. pixels at a focal length of 1000 px
# (threshold_px = threshold_mrad * f / 1000). A real 2D detector's ordinary error grows
# with the resolution the animal is seen at; 20 mrad is 16 px on the studio (f = 787) and
# 34 px on a 4-camera lab rig at f = 1675 whose detector errs by 8-11 px, so one default
# serves both (benchmarks/real_rig_bench.py; docs/geometry.md says how to pick another).
DEFAULT_THRESHOLD_MRAD = 20.0
# Ranking by inlier count already prefers a 3-view consensus to a pair; demanding 3 where
# 3 are present cost 1-10 % coverage on 4-camera rigs (real_rig_bench.py --sweep).
DEFAULT_MIN_INLIERS = 2
MODES = ("robust", "dlt")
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
    supporting each point; ``n_present`` (..., J) views with a usable detection;
    ``reprojection_error_inliers`` (..., J) mean distance in distorted pixels between the
    inlier views' detections and the point's projection; ``reprojection_error_present``
    (..., J) the same over every present view, outliers included (the figure to compare
    methods by: it does not improve by dropping views); both NaN where not valid.
    ``inliers`` (..., V, J) which views support each point; ``valid`` (..., J) a point was
    fitted (at least two views, and at least min(``min_inliers``, ``n_present``) inliers);
    ``swapped`` (..., V, J) True on both landmarks of a symmetric pair of ``skeleton``
    whose labels were exchanged in that view (see :meth:`relabel`). ``inliers`` refers to
    the detections so relabelled; ``refine_sequence`` and ``CausalRefiner.push`` take the
    raw detections with the result and relabel them.
    """

    points3d: np.ndarray
    n_inliers: np.ndarray
    n_present: np.ndarray
    reprojection_error_inliers: np.ndarray
    reprojection_error_present: np.ndarray
    inliers: np.ndarray
    valid: np.ndarray
    swapped: np.ndarray
    camera_names: tuple[str, ...]
    mode: str
    threshold_mrad: float
    min_inliers: int
    skeleton: Skeleton | None

    def relabel(self, values: np.ndarray) -> np.ndarray:
        """Per-view input (points2d (..., V, J, 2), confidence (..., V, J)) as it was fitted,
        i.e. with the symmetric labels exchanged where ``swapped``."""
        return apply_swaps(values, self.swapped, self.skeleton)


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


def _check_number(name: str, value: object, *, integer: bool, minimum: float) -> None:
    kinds = (int, np.integer) if integer else (int, float, np.number)
    if (
        isinstance(value, bool | np.bool_)
        or not isinstance(value, kinds)
        or not math.isfinite(value)  # type: ignore[arg-type]
        or not value >= minimum  # type: ignore[operator]
    ):
        what = "an integer" if integer else "a finite number"
        bound = f">= {minimum:g}" if integer else f"> {minimum:g}"
        raise ValueError(f"{name} must be {what} {bound}, got {value!r}")


def _check_arguments(
    points2d: np.ndarray,
    rig: Rig,
    confidence: np.ndarray | None,
    camera_names: Sequence[str] | None,
    mode: str,
    threshold_mrad: float,
    min_inliers: int,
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
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, MODES))}, got {mode!r}")
    if isinstance(threshold_mrad, bool) or not isinstance(threshold_mrad, int | float | np.number):
        raise ValueError(f"threshold_mrad must be a finite number > 0, got {threshold_mrad!r}")
    if not (math.isfinite(threshold_mrad) and threshold_mrad > 0):
        raise ValueError(f"threshold_mrad must be a finite number > 0, got {threshold_mrad!r}")
    _check_number("min_inliers", min_inliers, integer=True, minimum=2)
    if backend not in BACKENDS:
        raise ValueError(
            f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}"
        )
    _check_number("max_hypotheses", max_hypotheses, integer=True, minimum=1)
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


def _as_real(name: str, values: np.ndarray) -> np.ndarray:
    """float64 of a real-valued array; complex, time, text or object arrays are refused."""
    values = np.asarray(values)
    if values.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real numbers, got dtype {values.dtype}")
    return values.astype(np.float64, copy=False)


def triangulate(
    points2d: np.ndarray,
    rig: Rig,
    confidence: np.ndarray | None = None,
    *,
    camera_names: Sequence[str] | None = None,
    skeleton: Skeleton | None = None,
    mode: str = "robust",
    threshold_mrad: float = DEFAULT_THRESHOLD_MRAD,
    min_inliers: int = DEFAULT_MIN_INLIERS,
    backend: str = "auto",
    max_hypotheses: int = DEFAULT_MAX_HYPOTHESES,
) -> TriangulationResult:
    """Triangulate (F, V, J, 2) or (V, J, 2) distorted pixel detections (NaN = missing).

    ``confidence`` (F, V, J) or (V, J) weights each detection (0 or NaN = missing);
    ``camera_names`` (V) names the rig camera of each view, in the order of the view axis
    (default: the rig's own order, all of its cameras); ``skeleton`` is the landmark set
    of the detections, whose symmetric (left/right) pairs are resolved per view (None:
    labels are taken as detected); ``mode`` "robust" (RANSAC) or "dlt" (weighted least
    squares on every present view); ``threshold_mrad`` the inlier threshold as an angle
    (milliradians = pixels at a 1000 px focal length); ``min_inliers`` the views a robust
    fit needs where that many are present (at least 2 always); ``backend`` the compiled
    kernel or the pure-NumPy path ("auto": numba when installed); ``max_hypotheses`` caps
    the two-view hypotheses drawn per landmark.

    Returns a :class:`TriangulationResult` whose arrays have the input's shape without
    the view axis (``points3d`` (F, J, 3), ``n_inliers`` etc. (F, J)), plus the per-view
    ``inliers`` and ``swapped`` masks (F, V, J).
    """
    points2d = _as_real("points2d", points2d)
    if confidence is not None:
        confidence = _as_real("confidence", confidence)
    _check_arguments(
        points2d, rig, confidence, camera_names, mode, threshold_mrad, min_inliers, backend,
        max_hypotheses,
    )  # fmt: skip
    arrays = _rig_arrays(rig, camera_names)
    single = points2d.ndim == 3
    if single:
        points2d = points2d[None]
        confidence = None if confidence is None else confidence[None]
    n_frames, n_views, n_joints = points2d.shape[:3]
    swap_pairs = swap_pairs_for(skeleton, n_joints)
    out_points = np.empty((n_frames, n_joints, 3))
    out_inliers = np.zeros((n_frames, n_views, n_joints), dtype=bool)
    out_n_inliers = np.zeros((n_frames, n_joints), dtype=np.int64)
    out_n_present = np.zeros((n_frames, n_joints), dtype=np.int64)
    out_error_inliers = np.empty((n_frames, n_joints))
    out_error_present = np.empty((n_frames, n_joints))
    out_swapped = np.zeros((n_frames, n_views, n_joints), dtype=bool)
    outputs = (
        out_points, out_inliers, out_n_inliers, out_n_present, out_error_inliers,
        out_error_present, out_swapped,
    )  # fmt: skip
    settings = (
        float(threshold_mrad) / 1000.0,
        int(max_hypotheses),
        int(min_inliers),
        mode == "dlt",
        swap_pairs,
    )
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
            *settings,
            *outputs,
        )
    else:
        from inference.geometry.ransac_numpy import triangulate_frames as triangulate_numpy

        triangulate_numpy(points2d, confidence, arrays, *settings, *outputs)
    if single:
        outputs = tuple(a[0] for a in outputs)
    points, inliers, n_inliers, n_present, error_inliers, error_present, swapped = outputs
    return TriangulationResult(
        points3d=points,
        n_inliers=n_inliers,
        n_present=n_present,
        reprojection_error_inliers=error_inliers,
        reprojection_error_present=error_present,
        inliers=inliers,
        valid=n_inliers >= 2,
        swapped=swapped,
        camera_names=arrays.names,
        mode=mode,
        threshold_mrad=float(threshold_mrad),
        min_inliers=int(min_inliers),
        skeleton=skeleton,
    )


def warm_up(backend: str = "auto") -> float:
    """Compile the triangulation kernel (or load it from numba's cache); returns seconds.

    A long-running process (the pose server) calls this at start, so that its first
    frame is not delayed by the compiler (seconds on a fresh install, a fraction of a
    second once cached). Every call of :func:`triangulate` uses the one compiled
    signature exercised here. The NumPy backend needs no warm-up.
    """
    from inference.geometry.skeleton import MACAQUE
    from inference.geometry.studio_rig import studio_rig

    started = time.perf_counter()
    rig = studio_rig(4)
    points = np.zeros((1, MACAQUE.n_landmarks, 3)) + np.array([0.0, 0.0, 1.0])
    points2d = np.moveaxis(rig.project(points), 0, 1)  # (1, V, J, 2)
    triangulate(points2d, rig, skeleton=MACAQUE, backend=backend)
    triangulate(points2d, rig, np.ones(points2d.shape[:-1]), mode="dlt", backend=backend)
    return time.perf_counter() - started
