"""Where the animal is when no previous pose says so: foreground against the session's
background, and the point nearest the views' foreground centroids.

A recorded session is there whole, so each camera's background is the per-pixel median
of frames sampled evenly over the session's full trigger-index range (at 1/``scale``
resolution): a moving animal is in few of them and drops out. The same samples serve
every shard and every resumed run, so locating the animal is a function of the index's
own frames and the session. A pixel is foreground where its frame differs from the
background by more than ``threshold`` grey levels; the centroid of each view's foreground
is one ray, and the rays of the views with enough foreground are intersected in the
least-squares sense. (The live worker learns a running background instead, as it has
no future frames.)
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from inference.offline.detect import ViewFrame
from inference.workers.crop_plan import DEFAULT_EXTENT_M, AnimalEstimate

DEFAULT_SAMPLES = 31
DEFAULT_SCALE = 8
DEFAULT_THRESHOLD = 25.0  # grey levels out of 255
MIN_FOREGROUND_FRACTION = 0.0005  # of a view's downscaled pixels, below which it is noise


def small_grey(pixels: np.ndarray, scale: int) -> np.ndarray:
    """(H/scale, W/scale) float32 grey of a Mono8/Bayer (H, W) or RGB8 (H, W, 3) frame
    (a Bayer mosaic is close enough to grey once area-averaged)."""
    grey = (
        cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
        if pixels.ndim == 3
        else pixels
    )
    h, w = grey.shape
    size = (max(1, w // scale), max(1, h // scale))
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA).astype(np.float32)


def sample_indices(first: int, last: int, n_samples: int) -> np.ndarray:
    """``n_samples`` trigger indices spread evenly over ``first..last`` (fewer if the range is short)."""
    return np.unique(np.round(np.linspace(first, last, n_samples)).astype(np.int64))


class SessionBackground:
    """Per-camera median backgrounds and the animal's centre from the foreground."""

    def __init__(self, backgrounds: dict[str, np.ndarray], *, scale: int = DEFAULT_SCALE,
                 threshold: float = DEFAULT_THRESHOLD) -> None:  # fmt: skip
        self.backgrounds = backgrounds
        self.scale = scale
        self.threshold = float(threshold)

    @classmethod
    def of_session(cls, frames, first: int, last: int, n_samples: int = DEFAULT_SAMPLES,
                   scale: int = DEFAULT_SCALE) -> SessionBackground:  # fmt: skip
        """Backgrounds from ``n_samples`` indices of ``first..last`` of a :class:`SessionFrames`."""
        stacks: dict[str, list[np.ndarray]] = {}
        for k in sample_indices(first, last, n_samples):
            for view in frames.views(int(k)):
                if view is not None:
                    stacks.setdefault(view.camera.name, []).append(small_grey(view.pixels, scale))
        backgrounds = {
            name: np.median(np.stack(s), axis=0).astype(np.float32)
            for name, s in stacks.items()
            if len(s) >= 3
        }
        return cls(backgrounds, scale=scale)

    def centroid(self, view: ViewFrame) -> np.ndarray | None:
        """The view's foreground centroid in full-frame pixels (2,), or None."""
        background = self.backgrounds.get(view.camera.name)
        if background is None:
            return None
        small = small_grey(view.pixels, self.scale)
        if small.shape != background.shape:
            return None
        mask = np.abs(small - background) > self.threshold
        if mask.mean() < MIN_FOREGROUND_FRACTION:
            return None
        rows, cols = np.nonzero(mask)
        return (np.array([cols.mean(), rows.mean()]) + 0.5) * self.scale - 0.5

    def locate(self, views: Sequence[ViewFrame | None]) -> AnimalEstimate | None:
        """The 3D point nearest the foreground rays of >= 2 views, or None."""
        projectors, origins, index = [], [], None
        for view in views:
            if view is None:
                continue
            pixel = self.centroid(view)
            if pixel is None:
                continue
            camera, index = view.camera, view.trigger_index
            normalised = camera.undistort(pixel[None])[0]
            direction = camera.rotation.T @ np.array([normalised[0], normalised[1], 1.0])
            direction /= np.linalg.norm(direction)
            projectors.append(np.eye(3) - np.outer(direction, direction))
            origins.append(camera.center)
        if len(projectors) < 2:
            return None
        a = np.sum(projectors, axis=0)
        if np.linalg.cond(a) > 1e8:
            return None  # parallel rays: no intersection to speak of
        b = np.sum([p @ o for p, o in zip(projectors, origins, strict=True)], axis=0)
        return AnimalEstimate(np.linalg.solve(a, b), DEFAULT_EXTENT_M, "masks", int(index))
