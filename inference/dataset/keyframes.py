"""Keyframes: where the animal's 3D centre moved most, found from background subtraction.

Per view, OpenCV's Gaussian-mixture background subtractor (MOG2) separates the animal
from the enclosure; the centroid of each view's foreground is one ray towards the
animal; the rays of all views that see something are triangulated robustly (a view whose
foreground is a shadow or a reflection is an outlier of the consensus) into the 3D
centre. Keyframes are drawn with a density proportional to the centre's speed plus a
floor, so that moving stretches (where poses change) are sampled densely and quiet
stretches (sitting, standing) still get their share.

With two animals, k-means (k = 2) on each view's foreground pixel coordinates splits the
foreground into two centroids; which centroid is which animal in each view is resolved by
the triangulator as if the two were a left/right pair of landmarks.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from inference.geometry.rig import Rig
from inference.geometry.skeleton import Skeleton
from inference.geometry.triangulation import triangulate

# A silhouette's centroid is not the projection of one 3D point (the body's visible side
# differs per view): the consensus threshold is an angle of a few body radii at 2-3 m.
CENTRE_THRESHOLD_MRAD = 60.0
MIN_FOREGROUND_PX = 150
LEARN_FRAMES = 500  # frames MOG2 learns a background from when given none
DEFAULT_UNIFORM_SHARE = 0.3
_TWO_ANIMALS = Skeleton(
    landmarks=("animal_0", "animal_1"), edges=((0, 1),), symmetric_pairs=((0, 1),), root=0,
    name="two-animals",
)  # fmt: skip


@dataclass(frozen=True)
class CentreTrack:
    """``centres`` (F, A, 3) metres, NaN where fewer than two views agreed;
    ``centroids`` (F, V, A, 2) foreground centroids in distorted pixels (NaN: nothing seen);
    ``n_views`` (F, A) views supporting each centre."""

    centres: np.ndarray
    centroids: np.ndarray
    n_views: np.ndarray


def _check_frame(frame: np.ndarray, shape: tuple[int, ...] | None, what: str) -> np.ndarray:
    frame = np.asarray(frame)
    if (
        frame.ndim not in (2, 3)
        or frame.dtype != np.uint8
        or (frame.ndim == 3 and frame.shape[2] != 3)
    ):
        raise ValueError(
            f"{what} must be (H, W) or (H, W, 3) uint8, got {frame.shape} {frame.dtype}"
        )
    if shape is not None and frame.shape != shape:
        raise ValueError(f"{what} is {frame.shape}, the frames before it {shape}")
    return frame


def _learned_subtractor(learn: Sequence[np.ndarray], var_threshold: float, seed: int, shape):
    subtractor = cv2.createBackgroundSubtractorMOG2(
        history=len(learn), varThreshold=float(var_threshold), detectShadows=False
    )
    for i in np.random.default_rng(seed).permutation(len(learn)):
        subtractor.apply(_check_frame(learn[int(i)], shape, "a background frame"))
    return subtractor


def foreground(
    frames: Sequence[np.ndarray],
    background: Sequence[np.ndarray] | None = None,
    *,
    var_threshold: float = 16.0,
    learn_frames: int = LEARN_FRAMES,
    seed: int = 0,
) -> Iterator[np.ndarray]:
    """The (H, W) bool foreground of each of one view's frames, one at a time.

    ``frames`` is any sequence of (H, W[, 3]) uint8 images (an array, or a lazy reader:
    only the frames being classified are held). MOG2 first learns the background, then
    classifies every frame against it without learning, so the first frames are judged
    like the last. It learns from ``background`` frames of the empty enclosure where given
    (the reliable way); otherwise from up to ``learn_frames`` frames spread evenly over
    the sequence, in shuffled order so the model's history spans all of it: then an
    animal that stays in one place for most of the sequence becomes background. A 5 x 5
    opening removes sensor-noise speckle.
    """
    if len(frames) < 2:
        raise ValueError(f"background subtraction needs at least 2 frames, got {len(frames)}")
    shape = _check_frame(frames[0], None, "frame 0").shape
    if background is None:
        picks = np.unique(
            np.linspace(0, len(frames) - 1, min(len(frames), learn_frames)).astype(int)
        )
        learn: Sequence[np.ndarray] = [frames[int(i)] for i in picks]
    else:
        if len(background) < 1:
            raise ValueError("background needs at least 1 frame, got 0")
        learn = background
    subtractor = _learned_subtractor(learn, var_threshold, seed, shape)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    for t in range(len(frames)):
        fg = subtractor.apply(_check_frame(frames[t], shape, f"frame {t}"), learningRate=0.0)
        yield cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel) > 0


def foreground_masks(frames: Sequence[np.ndarray], background=None, **kwargs) -> np.ndarray:
    """(T, H, W) bool: :func:`foreground` of every frame, stacked (short sequences)."""
    return np.stack(list(foreground(frames, background, **kwargs)))


def mask_centroids(mask: np.ndarray, n_animals: int = 1, *, seed: int = 0) -> np.ndarray:
    """(A, 2) centroids (x, y) of a foreground mask (H, W): NaN where it holds fewer than
    ``MIN_FOREGROUND_PX`` pixels per animal; two animals are split by k-means."""
    rows, cols = np.nonzero(mask)
    out = np.full((n_animals, 2), np.nan)
    if len(rows) < MIN_FOREGROUND_PX * n_animals:
        return out
    xy = np.stack([cols, rows], axis=1).astype(np.float32)
    if n_animals == 1:
        out[0] = xy.mean(axis=0)
        return out
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.5)
    _, labels, centres = cv2.kmeans(xy, n_animals, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    counts = np.bincount(labels.ravel(), minlength=n_animals)
    centres = centres.astype(np.float64)
    centres[counts < MIN_FOREGROUND_PX] = np.nan
    return centres


def centre_track(
    views: Iterable[np.ndarray],
    rig: Rig,
    backgrounds: Iterable[np.ndarray | None] | None = None,
    *,
    camera_names: list[str] | None = None,
    n_animals: int = 1,
    threshold_mrad: float = CENTRE_THRESHOLD_MRAD,
) -> CentreTrack:
    """The 3D centre of each animal in every frame, from one frame stack per view.

    ``views``: per camera of ``camera_names`` (default: the rig's order) a sequence of the
    same T frames, (H, W[, 3]) uint8 (arrays or lazy readers; one frame is held at a time); ``backgrounds`` per camera frames of the empty
    enclosure (None: learn the background from the sequence; see :func:`foreground_masks`).
    """
    if n_animals not in (1, 2):
        raise ValueError(f"n_animals must be 1 or 2, got {n_animals!r}")
    names = list(rig.names) if camera_names is None else list(camera_names)
    per_view = []
    views = list(views)
    backgrounds = [None] * len(views) if backgrounds is None else list(backgrounds)
    if len(views) != len(names) or len(backgrounds) != len(names):
        raise ValueError(
            f"{len(views)} frame stacks and {len(backgrounds)} backgrounds for {len(names)} cameras"
        )
    for name, frames, background in zip(names, views, backgrounds, strict=True):
        masks = foreground(frames, background)
        per_view.append(np.stack([mask_centroids(m, n_animals) for m in masks]))
        if per_view[-1].shape[0] != per_view[0].shape[0]:
            raise ValueError(
                f"camera {name}: {per_view[-1].shape[0]} frames, the first view has {per_view[0].shape[0]}"
            )
    centroids = np.stack(per_view, axis=1)  # (F, V, A, 2)
    result = triangulate(
        centroids,
        rig,
        camera_names=names,
        skeleton=_TWO_ANIMALS if n_animals == 2 else None,
        threshold_mrad=threshold_mrad,
    )
    # the triangulator's per-view label exchanges, applied, make animal a the same in every view
    centroids = result.relabel(centroids) if n_animals == 2 else centroids
    centres = _continue_identities(result.points3d) if n_animals == 2 else result.points3d
    return CentreTrack(centres=centres, centroids=centroids, n_views=result.n_inliers)


def _continue_identities(centres: np.ndarray) -> np.ndarray:
    """Per frame, order the two centres (F, 2, 3) so each is nearest its previous position."""
    out = centres.copy()
    last = out[0].copy()
    for t in range(1, len(out)):
        a, b = out[t]
        if np.all(np.isfinite(last)) and np.all(np.isfinite(out[t])):
            keep = np.linalg.norm(a - last[0]) + np.linalg.norm(b - last[1])
            swap = np.linalg.norm(b - last[0]) + np.linalg.norm(a - last[1])
            if swap < keep:
                out[t] = out[t, ::-1]
        last = np.where(np.isfinite(out[t]), out[t], last)
    return out


def centre_speed(centres: np.ndarray, fps: float) -> np.ndarray:
    """(F,) speed in m/s of the centre (F, A, 3) or (F, 3), the fastest animal; gaps
    are bridged by linear interpolation (frames where no centre was found)."""
    centres = np.asarray(centres, dtype=np.float64)
    if centres.ndim == 2:
        centres = centres[:, None]
    filled = centres.copy()
    t = np.arange(len(centres))
    for a in range(centres.shape[1]):
        for k in range(3):
            column = filled[:, a, k]
            good = np.isfinite(column)
            if good.sum() >= 2:
                filled[:, a, k] = np.interp(t, t[good], column[good])
            else:
                filled[:, a, k] = 0.0
    step = np.linalg.norm(np.diff(filled, axis=0), axis=-1).max(axis=1) * fps
    return np.concatenate([step[:1], step]) if len(step) else np.zeros(len(centres))


def keyframe_count(n_frames: int, *, count: int | None = None, ratio: float | None = None) -> int:
    """The number of keyframes asked for by a count or a ratio of ``n_frames``."""
    if (count is None) == (ratio is None):
        raise ValueError("give exactly one of count and ratio")
    if count is not None:
        if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
            raise ValueError(f"keyframe count must be an integer >= 1, got {count!r}")
        n = int(count)
    else:
        if not 0.0 < float(ratio) <= 1.0:
            raise ValueError(f"keyframe ratio must be within (0, 1], got {ratio!r}")
        n = max(1, round(float(ratio) * n_frames))
    if n > n_frames:
        raise ValueError(f"asked for {n} keyframes of a {n_frames}-frame sequence")
    return n


def select_keyframes(
    speed: np.ndarray,
    *,
    count: int | None = None,
    ratio: float | None = None,
    uniform_share: float = DEFAULT_UNIFORM_SHARE,
) -> np.ndarray:
    """Sorted frame indices, ``count`` of them (or ``ratio`` of the frames), placed at equal
    steps of the cumulative density ``(1 - s) * speed / mean(speed) + s``: where the centre
    moved most, with ``s = uniform_share`` of the density spread evenly over time."""
    speed = np.asarray(speed, dtype=np.float64)
    if speed.ndim != 1 or not np.all(np.isfinite(speed)) or np.any(speed < 0):
        raise ValueError("speed must be a finite, non-negative (F,) array")
    if not 0.0 <= uniform_share <= 1.0:
        raise ValueError(f"uniform_share must be within 0..1, got {uniform_share!r}")
    n = keyframe_count(len(speed), count=count, ratio=ratio)
    mean = speed.mean()
    density = (1.0 - uniform_share) * (speed / mean if mean > 0 else 1.0) + uniform_share
    cumulative = np.cumsum(density)
    targets = (np.arange(n) + 0.5) / n * cumulative[-1]
    chosen = np.searchsorted(cumulative, targets)
    # equal targets can fall in one frame where the density spikes; spread them to neighbours
    chosen = np.minimum(chosen, len(speed) - 1)
    taken = np.zeros(len(speed), dtype=bool)
    for i, frame in enumerate(chosen):
        free = np.flatnonzero(~taken)
        frame = free[np.argmin(np.abs(free - frame))]
        taken[frame] = True
        chosen[i] = frame
    return np.sort(chosen)


def uniform_keyframes(n_frames: int, n: int) -> np.ndarray:
    """``n`` frames evenly spaced over ``n_frames`` (the baseline)."""
    return np.unique(np.floor((np.arange(n) + 0.5) * n_frames / n).astype(int))


def distribution_distance(sample: np.ndarray, population: np.ndarray) -> float:
    """Kolmogorov-Smirnov distance between two 1D samples' empirical distributions."""
    sample, population = np.sort(sample), np.sort(population)
    grid = np.concatenate([sample, population])
    a = np.searchsorted(sample, grid, side="right") / len(sample)
    b = np.searchsorted(population, grid, side="right") / len(population)
    return float(np.max(np.abs(a - b)))
