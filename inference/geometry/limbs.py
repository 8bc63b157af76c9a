"""Limb lengths along a skeleton's kinematic tree: per frame, robust over time, and online.

A limb is one edge (parent, child) of :class:`~inference.geometry.skeleton.Skeleton`,
in the skeleton's root-first edge order; ``E`` below is the number of edges.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from inference.geometry.skeleton import MACAQUE, Skeleton


def edge_arrays(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """(parents (E,), children (E,)) landmark indices of the skeleton's edges."""
    edges = np.array(skeleton.edges, dtype=np.intp).reshape(-1, 2)
    return edges[:, 0], edges[:, 1]


def limb_lengths_per_frame(points3d: np.ndarray, skeleton: Skeleton = MACAQUE) -> np.ndarray:
    """(..., J, 3) landmark positions -> (..., E) limb lengths; NaN where an end is missing."""
    points3d = np.asarray(points3d, dtype=np.float64)
    if points3d.ndim < 2 or points3d.shape[-2:] != (skeleton.n_landmarks, 3):
        raise ValueError(
            f"points3d must have shape (..., {skeleton.n_landmarks}, 3), got {points3d.shape}"
        )
    parents, children = edge_arrays(skeleton)
    return np.linalg.norm(points3d[..., children, :] - points3d[..., parents, :], axis=-1)


def _nanmedian_columns(lengths: np.ndarray) -> np.ndarray:
    """(T, E) -> (E,) median of each column's finite values, NaN for an all-NaN column."""
    out = np.full(lengths.shape[1], np.nan)
    seen = np.isfinite(lengths).any(axis=0)
    if seen.any():
        out[seen] = np.nanmedian(lengths[:, seen], axis=0)
    return out


def median_limb_lengths(points3d: np.ndarray, skeleton: Skeleton = MACAQUE) -> np.ndarray:
    """(F, J, 3) a sequence -> (E,) median length of each limb over the frames where both
    ends are finite; NaN for a limb never seen whole. The median shrugs off the frames
    where a per-frame triangulation went wrong."""
    lengths = limb_lengths_per_frame(points3d, skeleton)
    if lengths.ndim != 2:
        raise ValueError(f"points3d must have shape (F, J, 3), got {np.shape(points3d)}")
    return _nanmedian_columns(lengths)


def limb_length_spread(points3d: np.ndarray, skeleton: Skeleton = MACAQUE) -> np.ndarray:
    """(F, J, 3) a sequence -> (E,) std / mean of each limb's length over time (finite
    frames only; NaN for a limb seen whole in fewer than two frames)."""
    lengths = limb_lengths_per_frame(points3d, skeleton)
    if lengths.ndim != 2:
        raise ValueError(f"points3d must have shape (F, J, 3), got {np.shape(points3d)}")
    out = np.full(lengths.shape[1], np.nan)
    enough = np.isfinite(lengths).sum(axis=0) >= 2
    if enough.any():
        kept = lengths[:, enough]
        out[enough] = np.nanstd(kept, axis=0) / np.nanmean(kept, axis=0)
    return out


class RunningLimbLengths:
    """Median limb lengths over a bounded history of frames, updated one frame at a time.

    Memory and the cost of :attr:`lengths` are bounded by ``history_frames``; a limb not
    yet seen whole has length NaN.
    """

    def __init__(self, skeleton: Skeleton = MACAQUE, *, history_frames: int = 900) -> None:
        if isinstance(history_frames, bool) or not isinstance(history_frames, int) or history_frames < 1:
            raise ValueError(f"history_frames must be an integer >= 1, got {history_frames!r}")
        self._skeleton = skeleton
        self._history: deque[np.ndarray] = deque(maxlen=history_frames)
        self._lengths = np.full(len(skeleton.edges), np.nan)
        self._stale = False

    def update(self, points3d: np.ndarray) -> None:
        """Add one frame's (J, 3) positions (NaN = missing)."""
        lengths = limb_lengths_per_frame(points3d, self._skeleton)
        if lengths.ndim != 1:
            raise ValueError(
                f"points3d must have shape ({self._skeleton.n_landmarks}, 3), got {np.shape(points3d)}"
            )
        if np.isfinite(lengths).any():
            self._history.append(lengths)
            self._stale = True

    @property
    def n_frames(self) -> int:
        """Frames in the history that had at least one whole limb."""
        return len(self._history)

    @property
    def lengths(self) -> np.ndarray:
        """(E,) median length of each limb over the history, metres."""
        if self._stale:
            self._lengths = _nanmedian_columns(np.stack(self._history))
            self._stale = False
        return self._lengths.copy()
