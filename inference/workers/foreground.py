"""Find the animal when tracking is lost: foreground masks and their triangulated centroid.

Each camera keeps a running background at about 160 px wide (an exponential average
of its frames, so a scene that changes slowly is learned and a moving animal is not);
a pixel is foreground where the frame differs from it by more than ``threshold``. The
centroid of each view's largest foreground blob is one ray; the rays of the views with enough
foreground are intersected in the least-squares sense (the point nearest all of them). The
estimate is cropped with ``MASK_EXTENT_M``, wide enough for that centroid's error.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from inference.geometry.camera import Camera
from inference.workers.crop_plan import MASK_EXTENT_M, AnimalEstimate

MASK_WIDTH_PX = 160  # masks are computed at about this width, whatever the camera's
DEFAULT_THRESHOLD = 20.0  # grey levels out of 255
DEFAULT_LEARNING_RATE = 0.05  # per frame: the background forgets in ~20 frames
MIN_FOREGROUND_FRACTION = 0.0005  # of a view's (downscaled) pixels, below which it is noise


def to_grey(pixels: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of a Mono8/Bayer (H, W) or RGB8 (H, W, 3) frame (a Bayer mosaic is
    close enough to grey once downscaled)."""
    if pixels.ndim == 3:
        return cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
    return pixels


class ForegroundLocator:
    """Running backgrounds of ``cameras`` and the animal's centroid from their masks."""

    def __init__(
        self,
        cameras: Sequence[Camera],
        *,
        scale: int | None = None,
        threshold: float = DEFAULT_THRESHOLD,
        learning_rate: float = DEFAULT_LEARNING_RATE,
    ) -> None:
        if scale is not None and (not isinstance(scale, int) or scale < 1):
            raise ValueError(f"foreground scale must be an integer >= 1, got {scale!r}")
        if not 0 < learning_rate <= 1:
            raise ValueError(f"foreground learning_rate must be in (0, 1], got {learning_rate!r}")
        self.cameras = {c.name: c for c in cameras}
        self.scale = scale
        self.threshold = float(threshold)
        self.learning_rate = float(learning_rate)
        self._background: dict[str, np.ndarray] = {}

    def _scale(self, width: int) -> int:
        return self.scale or max(1, width // MASK_WIDTH_PX)

    def _small(self, pixels: np.ndarray) -> np.ndarray:
        grey = to_grey(pixels)
        h, w = grey.shape
        scale = self._scale(w)
        if scale == 1:
            return grey.astype(np.float32)
        return cv2.resize(
            grey, (max(1, w // scale), max(1, h // scale)), interpolation=cv2.INTER_AREA
        ).astype(np.float32)

    def update(self, camera: str, pixels: np.ndarray) -> np.ndarray | None:
        """Learn the frame; return the view's foreground centroid in full-frame pixels
        (2,), or None while the background is new or the view shows no foreground."""
        small = self._small(pixels)
        background = self._background.get(camera)
        if background is None or background.shape != small.shape:
            self._background[camera] = small
            return None
        mask = (np.abs(small - background) > self.threshold).astype(np.uint8)
        background += self.learning_rate * (small - background)
        if mask.mean() < MIN_FOREGROUND_FRACTION:
            return None
        # The largest blob: the animal, not the fading ghost of where it was when the
        # background was first learned, nor specks of noise.
        count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count < 2:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[best, cv2.CC_STAT_AREA] < MIN_FOREGROUND_FRACTION * mask.size:
            return None
        scale = self._scale(pixels.shape[1])
        return (centroids[best] + 0.5) * scale - 0.5

    def locate(
        self, centroids: Mapping[str, np.ndarray], trigger_index: int
    ) -> AnimalEstimate | None:
        """The 3D point nearest the centroid rays of >= 2 views, or None."""
        origins, directions = [], []
        for name, pixel in centroids.items():
            camera = self.cameras[name]
            normalised = camera.undistort(np.asarray(pixel, dtype=np.float64)[None])[0]
            ray_cam = np.array([normalised[0], normalised[1], 1.0])
            direction = camera.rotation.T @ ray_cam
            origins.append(camera.center)
            directions.append(direction / np.linalg.norm(direction))
        if len(origins) < 2:
            return None
        eye = np.eye(3)
        projectors = [eye - np.outer(d, d) for d in directions]
        a = np.sum(projectors, axis=0)
        b = np.sum([p @ o for p, o in zip(projectors, origins, strict=True)], axis=0)
        if np.linalg.cond(a) > 1e8:
            return None  # parallel rays: no intersection to speak of
        centre = np.linalg.solve(a, b)
        return AnimalEstimate(centre, MASK_EXTENT_M, "masks", trigger_index)
