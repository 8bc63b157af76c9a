"""Causal, fixed-lag refinement: the sequence objective over a sliding window, live.

Each :meth:`CausalRefiner.push` adds one frame, re-solves the objective of
:mod:`inference.geometry.refine_problem` over the newest ``window_frames`` frames (warm
started from the previous solve) and returns the frame ``lag_frames`` back, which has
then seen ``lag_frames`` frames of future evidence. Frames that leave the window are
final; the last two of them stay in the smoothness term as fixed values, so the
estimate runs on smoothly across the window's start. Limb lengths are the running
median of the per-frame input's limb lengths over a bounded history, learned only from
landmarks RANSAC kept ``MIN_LIMB_VIEWS`` views of, and held as a prior only once measured
in ``MIN_LIMB_SIGHTINGS`` frames.

Per-frame cost is bounded: the window, the solver's iterations per frame
(``iterations_per_frame``; the warm start leaves little to do) and the limb history
are all of fixed size. The window is solved by the compiled kernel of
:mod:`inference.geometry.causal_kernel` (~1.5 ms a frame at 62 views on one core);
``solver=CausalSolver.SPARSE`` runs the reference (``SequenceProblem`` with scipy, the
offline refiner's solver, ~10x slower), which gives the same frames to ~1e-13 m.

Missing data: a landmark not seen (triangulated, or in two views) at a frame is carried
by the limb and smoothness terms for up to ``max_gap_frames`` frames after its last
sighting, and is NaN after that until it is seen again.
"""

from __future__ import annotations

import enum
import time
from collections import deque
from typing import Any

import numpy as np

from inference.geometry import causal_kernel
from inference.geometry.limbs import edge_arrays, limb_lengths_per_frame
from inference.geometry.packed_cameras import pack_camera_array
from inference.geometry.refine import (
    DEFAULT_MAX_GAP_FRAMES,
    check_camera_names,
    check_confidence,
    check_inliers,
    check_points2d,
    relabel_as_fitted,
)
from inference.geometry.refine_problem import (
    DEFAULT_WEIGHTS,
    MAX_PREFIX_FRAMES,
    FrameEvidence,
    RefinementWeights,
    RobustLoss,
    SequenceProblem,
    frame_evidence,
    observation_weights,
)
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE, Skeleton

DEFAULT_LAG_FRAMES = 5
DEFAULT_WINDOW_FRAMES = 15
DEFAULT_ITERATIONS_PER_FRAME = 3
MIN_WINDOW_FRAMES = 3  # the smallest window with one second difference
# A limb's length enters the running median only where RANSAC kept at least this many
# views of both its ends (with fewer, a live detector's confusions, e.g. a hand collapsed
# onto the other hand, triangulate to lengths that are tens of centimetres off), and
# becomes a prior only once it has been measured in this many frames: the limb term is
# quadratic (1 mm) while the reprojection is robust, so one bad early length would
# otherwise drag the whole skeleton away from good evidence (benchmarks/live_refine_diag.py).
MIN_LIMB_VIEWS = 3
MIN_LIMB_SIGHTINGS = 5


class CausalSolver(enum.Enum):
    """How the window is solved: the same objective and iteration either way."""

    COMPILED = "compiled"  # inference.geometry.causal_kernel: one numba call, ~1 ms at 62 views
    SPARSE = "sparse"  # the reference: SequenceProblem + scipy sparse + banded Cholesky


_LOSS_CODES = {
    RobustLoss.LINEAR: causal_kernel.LOSS_LINEAR,
    RobustLoss.SOFT_L1: causal_kernel.LOSS_SOFT_L1,
    RobustLoss.CAUCHY: causal_kernel.LOSS_CAUCHY,
}
# gauss_newton.solve_robust_least_squares's defaults, which the reference path uses
_STEP_TOLERANCE = 1e-6
_COST_TOLERANCE = 1e-6


def _is_count(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


class CausalRefiner:
    """Refine a live pose stream one frame at a time, ``lag_frames`` behind the input."""

    def __init__(
        self,
        rig: Rig,
        *,
        lag_frames: int = DEFAULT_LAG_FRAMES,
        window_frames: int = DEFAULT_WINDOW_FRAMES,
        weights: RefinementWeights = DEFAULT_WEIGHTS,
        skeleton: Skeleton = MACAQUE,
        max_gap_frames: int = DEFAULT_MAX_GAP_FRAMES,
        limb_history_frames: int = 900,
        iterations_per_frame: int = DEFAULT_ITERATIONS_PER_FRAME,
        solver: CausalSolver = CausalSolver.COMPILED,
    ) -> None:
        if not isinstance(rig, Rig):
            raise TypeError(f"rig must be a Rig, got {type(rig).__name__}")
        if not _is_count(lag_frames) or lag_frames < 0:
            raise ValueError(f"lag_frames must be an integer >= 0, got {lag_frames!r}")
        smallest = max(MIN_WINDOW_FRAMES, lag_frames + 1)
        if not _is_count(window_frames) or window_frames < smallest:
            raise ValueError(
                f"window_frames must be an integer >= max({MIN_WINDOW_FRAMES}, lag_frames + 1) = "
                f"{smallest}, got {window_frames!r}"
            )
        if not _is_count(max_gap_frames) or max_gap_frames < 0:
            raise ValueError(f"max_gap_frames must be an integer >= 0, got {max_gap_frames!r}")
        if not _is_count(iterations_per_frame) or iterations_per_frame < 1:
            raise ValueError(f"iterations_per_frame must be an integer >= 1, got {iterations_per_frame!r}")
        if not isinstance(solver, CausalSolver):
            raise ValueError(f"solver must be a CausalSolver, got {solver!r}")
        self._solver = solver
        self._rig = rig
        self._cameras = pack_camera_array(rig)
        self._rotations = np.ascontiguousarray(rig.extrinsics[:, :, :3])
        self._translations = np.ascontiguousarray(rig.extrinsics[:, :, 3])
        parents, children = edge_arrays(skeleton)
        self._parents, self._children = np.ascontiguousarray(parents), np.ascontiguousarray(children)
        self._params = np.array(
            [
                _LOSS_CODES[weights.loss],
                weights.reprojection_scale_px,
                weights.limb_sigma_m,
                weights.smoothness_sigma_m,
                weights.anchor_sigma_m,
            ],
            dtype=np.float64,
        )
        self._smoothness: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        # The compiled solver reads the window's evidence from rings, one slot a frame
        # (frame k of the sequence in slot k % window), so no push copies the window.
        n_views, n_landmarks = len(rig), skeleton.n_landmarks
        self._ring_target = np.zeros((int(window_frames), n_views, n_landmarks, 2))
        self._ring_metric = np.zeros((int(window_frames), n_views, n_landmarks, 2, 2))
        self._ring_observed = np.zeros((int(window_frames), n_views, n_landmarks), dtype=np.bool_)
        self._lag = int(lag_frames)
        self._window = int(window_frames)
        self._weights = weights
        self._skeleton = skeleton
        self._max_gap = int(max_gap_frames)
        self._iterations = int(iterations_per_frame)
        self._limbs = causal_kernel.RunningLimbMedian(len(skeleton.edges), limb_history_frames)
        self._reset_window()

    def _reset_window(self) -> None:
        self._evidence: deque[FrameEvidence] = deque()
        self._anchors: deque[np.ndarray] = deque()  # (J, 3) starting estimate per frame
        self._estimates: deque[np.ndarray] = deque()  # (J, 3) latest solution per frame
        self._prefix: deque[np.ndarray] = deque(maxlen=MAX_PREFIX_FRAMES)  # final frames
        # Sightings of the frames an output may look back or ahead to.
        self._sightings: deque[np.ndarray] = deque(maxlen=self._max_gap + self._lag + 1)
        self._frames_pushed = 0
        self._frames_returned = 0

    # -- properties -----------------------------------------------------------------------

    @property
    def lag_frames(self) -> int:
        return self._lag

    @property
    def window_frames(self) -> int:
        return self._window

    @property
    def limb_lengths(self) -> np.ndarray:
        """(E,) the running median limb lengths in use, metres (NaN: not yet seen)."""
        return self._limbs.lengths

    # -- the stream -----------------------------------------------------------------------

    def push(
        self,
        points2d: Any,
        initial: Any,
        confidence: Any = None,
        inliers: Any = None,
    ) -> np.ndarray | None:
        """Add one frame; return the refined (J, 3) frame ``lag_frames`` back, or None
        while the first ``lag_frames`` frames fill the lag.

        ``points2d`` (V, J, 2) distorted pixels (NaN = missing) and ``confidence`` (V, J)
        >= 0 are the frame's raw detections, as given to ``triangulate``. ``initial`` is
        the frame's triangulation: its single-frame ``TriangulationResult`` (anything
        with ``points3d`` (J, 3) and optionally ``inliers``, ``swapped`` (V, J) bool and
        ``camera_names``), whose left/right relabelling is applied to the detections
        here; or a plain (J, 3) array of points (NaN = missing) with, optionally,
        RANSAC's view mask as ``inliers`` (V, J) bool.
        """
        n_views, n_landmarks = len(self._rig), self._skeleton.n_landmarks
        points2d = check_points2d(points2d, n_views, n_landmarks, single_frame=True)
        shape = (n_views, n_landmarks)
        swapped = None
        from_result = hasattr(initial, "points3d")
        if from_result:
            if inliers is not None:
                raise ValueError("inliers given twice: as an argument and in initial; pass one")
            check_camera_names(initial, self._rig)
            inliers = getattr(initial, "inliers", None)
            swapped = check_inliers(getattr(initial, "swapped", None), shape, "initial.swapped")
            initial_points3d, what = initial.points3d, "initial.points3d"
        else:
            initial_points3d, what = initial, "initial"
        initial_points3d = np.asarray(initial_points3d, dtype=np.float64)
        if initial_points3d.shape != (n_landmarks, 3):
            raise ValueError(f"{what} must have shape ({n_landmarks}, 3), got {initial_points3d.shape}")
        confidence = check_confidence(confidence, shape)
        inliers = check_inliers(inliers, shape, "initial.inliers" if from_result else "inliers")
        points2d, confidence = relabel_as_fitted(
            swapped, points2d, confidence, getattr(initial, "skeleton", None) or self._skeleton
        )
        weight = observation_weights(
            points2d[None],
            None if confidence is None else confidence[None],
            None if inliers is None else inliers[None],
            self._weights.outlier_weight,
        )
        slot = self._frames_pushed % self._window
        if self._solver is CausalSolver.COMPILED:
            causal_kernel.frame_evidence_into(
                self._cameras, points2d, weight[0], self._ring_target[slot], self._ring_metric[slot],
                self._ring_observed[slot],
            )
            n_views_seen = self._ring_observed[slot].sum(axis=0)
        else:
            evidence = frame_evidence(self._cameras, points2d[None], weight)
            self._evidence.append(evidence)
            n_views_seen = evidence.n_views[0]
        triangulated = np.isfinite(initial_points3d).all(axis=-1)
        self._sightings.append(triangulated | (n_views_seen >= 2))
        self._limbs.update(limb_lengths_per_frame(self._trusted(initial_points3d, inliers), self._skeleton))

        start = self._fill_start(initial_points3d, triangulated)
        self._anchors.append(start)
        self._estimates.append(start)
        if len(self._estimates) > self._window:
            self._prefix.append(self._estimates.popleft())
            self._anchors.popleft()
            if self._evidence:
                self._evidence.popleft()
        self._frames_pushed += 1
        self._solve_window()

        if self._frames_pushed <= self._lag:
            return None
        return self._take(1)[0]

    def flush(self) -> np.ndarray:
        """(n, J, 3) the frames pushed but not yet returned (n <= lag_frames), refined with
        all the evidence there is; then start a new sequence (limb history kept)."""
        remaining = self._frames_pushed - self._frames_returned
        out = self._take(remaining) if remaining else np.zeros((0, self._skeleton.n_landmarks, 3))
        self._reset_window()
        return out

    # -- internals ------------------------------------------------------------------------

    def _trusted(self, points3d: np.ndarray, inliers: np.ndarray | None) -> np.ndarray:
        """The landmarks whose lengths may be learned: NaN where RANSAC kept fewer than
        ``MIN_LIMB_VIEWS`` views (all of them without RANSAC's masks)."""
        if inliers is None:
            return points3d
        return np.where((inliers.sum(axis=0) >= MIN_LIMB_VIEWS)[:, None], points3d, np.nan)

    def _limb_prior(self) -> np.ndarray:
        """(E,) the limb lengths the solver holds the skeleton to (NaN: no prior yet)."""
        lengths = self._limbs.lengths
        return np.where(self._limbs.sightings >= MIN_LIMB_SIGHTINGS, lengths, np.nan)

    def _fill_start(self, initial: np.ndarray, triangulated: np.ndarray) -> np.ndarray:
        """A finite start for the new frame: the input where finite, else the landmark's
        latest estimate, else the centroid of what is there (the solver needs numbers)."""
        if triangulated.all():
            return initial.copy()
        if self._estimates:
            previous = self._estimates[-1]
        elif self._prefix:
            previous = self._prefix[-1]
        else:
            centroid = initial[triangulated].mean(axis=0) if triangulated.any() else np.zeros(3)
            previous = np.broadcast_to(centroid, initial.shape)
        return np.where(triangulated[:, None], initial, previous)

    def _solve_window(self) -> None:
        if self._solver is CausalSolver.COMPILED:
            self._solve_window_compiled()
        else:
            self._solve_window_sparse()

    def _solve_window_compiled(self) -> None:
        n_frames = len(self._estimates)
        prefix = np.stack(self._prefix) if self._prefix else np.zeros((0, self._skeleton.n_landmarks, 3))
        key = (prefix.shape[0], n_frames)
        if key not in self._smoothness:  # a handful of shapes: the window filling, then steady
            self._smoothness[key] = causal_kernel.second_differences(*key, self._weights.smoothness_sigma_m)
        smooth_d, smooth_s = self._smoothness[key]
        lengths = self._limb_prior()
        known = np.isfinite(lengths)  # the kernel takes the limbs of known length only
        slots = np.arange(self._frames_pushed - n_frames, self._frames_pushed) % self._window
        solution, _, _ = causal_kernel.solve_window(
            np.stack(self._estimates),
            np.stack(self._anchors),
            prefix,
            self._rotations,
            self._translations,
            self._ring_target,
            self._ring_metric,
            self._ring_observed,
            slots,
            self._parents[known],
            self._children[known],
            lengths[known],
            smooth_d,
            smooth_s,
            self._params,
            self._iterations,
            _STEP_TOLERANCE,
            _COST_TOLERANCE,
        )
        self._estimates = deque(solution)

    def _solve_window_sparse(self) -> None:
        evidence = FrameEvidence(
            np.concatenate([e.normalised for e in self._evidence]),
            np.concatenate([e.lens for e in self._evidence]),
            np.concatenate([e.weight for e in self._evidence]),
        )
        prefix = np.stack(self._prefix) if self._prefix else None
        problem = SequenceProblem(
            self._rig,
            evidence,
            self._skeleton,
            self._limb_prior(),
            np.stack(self._anchors),
            self._weights,
            prefix=prefix,
        )
        solution = problem.solve(np.stack(self._estimates), self._iterations)
        self._estimates = deque(solution)

    def _take(self, count: int) -> np.ndarray:
        """The next ``count`` unreturned frames, NaN where a landmark has gone unseen too long."""
        frames = []
        for _ in range(count):
            behind = self._frames_pushed - 1 - self._frames_returned  # frames after it
            estimate = self._estimates[len(self._estimates) - 1 - behind]
            # Sightings at or before this frame, newest last, within max_gap_frames.
            end = len(self._sightings) - behind
            recent = list(self._sightings)[max(0, end - self._max_gap - 1) : end]
            seen = np.any(recent, axis=0)
            frames.append(np.where(seen[:, None], estimate, np.nan))
            self._frames_returned += 1
        return np.stack(frames)


def warm_up_refiner(frames: int = 3) -> float:
    """Compile the causal refiner's kernels (or load them from numba's cache); returns
    seconds. The pose server calls it at start with :func:`warm_up`: on a fresh install the
    first refined frame otherwise waits for the compiler and the live stream falls
    seconds behind (seen in ``oms demo``: p50 latency 9 s instead of 55 ms)."""
    from inference.geometry.studio_rig import studio_rig

    started = time.perf_counter()
    rig = studio_rig(4)
    refiner = CausalRefiner(rig, lag_frames=0, window_frames=MIN_WINDOW_FRAMES)
    # a plausible standing pose 1 m up in the middle of the studio, moving a little
    base = np.zeros((MACAQUE.n_landmarks, 3)) + np.array([0.0, 0.0, 1.0])
    base += np.linspace(-0.2, 0.2, MACAQUE.n_landmarks)[:, None] * np.array([1.0, 0.3, 0.5])
    for k in range(frames):
        points3d = base + 0.01 * k
        points2d = np.moveaxis(rig.project(points3d[None]), 0, 1)[0]  # (V, J, 2)
        refiner.push(points2d, points3d, np.ones(points2d.shape[:-1]))
    return time.perf_counter() - started
