"""Square crops around an animal and the mapping of crop coordinates back to the frame.

Pixel convention everywhere: coordinates are of pixel centres, the top-left pixel's
centre is (0, 0). A crop box is integer-aligned (``x0``, ``y0`` its top-left corner in
frame pixels, ``side`` its width = height), so cropping is an exact resize of a
sub-image: a frame point ``u`` lands at ``(u + 0.5 - x0) * S / side - 0.5`` in an
``S``-pixel crop. Pixels outside the frame are black.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CropBox:
    """An integer-aligned square in frame pixels: top-left corner and side."""

    x0: int
    y0: int
    side: int

    def __post_init__(self) -> None:
        if self.side < 1:
            raise ValueError(f"crop side must be >= 1 px, got {self.side!r}")

    def to_crop(self, points: np.ndarray, size: int) -> np.ndarray:
        """Frame pixels (..., 2) -> pixels of a ``size``-pixel crop (..., 2)."""
        k = size / self.side
        origin = np.array([self.x0, self.y0], dtype=np.float64)
        return (np.asarray(points, dtype=np.float64) + 0.5 - origin) * k - 0.5

    def to_frame(self, points: np.ndarray, size: int) -> np.ndarray:
        """Pixels of a ``size``-pixel crop (..., 2) -> frame pixels (..., 2)."""
        k = size / self.side
        origin = np.array([self.x0, self.y0], dtype=np.float64)
        return (np.asarray(points, dtype=np.float64) + 0.5) / k + origin - 0.5


def box_around(
    points: np.ndarray, scale: float = 1.3, shift: tuple[float, float] = (0.0, 0.0)
) -> CropBox:
    """The square around the finite points (N, 2): ``scale`` times their larger extent,
    centred on their bounding box's centre moved by ``shift`` (fractions of the side)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    finite = points[np.all(np.isfinite(points), axis=-1)]
    if not len(finite):
        raise ValueError("a crop box needs at least one finite point")
    if not scale > 0:
        raise ValueError(f"crop scale must be > 0, got {scale!r}")
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    side = max(float(np.max(hi - lo)) * scale, 8.0)
    centre = (lo + hi) / 2.0 + np.asarray(shift, dtype=np.float64) * side
    side_px = max(1, round(side))
    x0, y0 = np.floor(centre + 0.5 - side_px / 2.0).astype(int)
    return CropBox(int(x0), int(y0), int(side_px))


def crop_image(image: np.ndarray, box: CropBox, size: int) -> np.ndarray:
    """The ``size`` x ``size`` crop of ``image`` (H, W) or (H, W, C) over ``box``.

    Downscaling averages pixels (``INTER_AREA``), upscaling interpolates linearly; the
    part of the box outside the frame is black.
    """
    height, width = image.shape[:2]
    x1, y1 = box.x0 + box.side, box.y0 + box.side
    sub = np.zeros((box.side, box.side, *image.shape[2:]), dtype=image.dtype)
    ix0, iy0 = max(box.x0, 0), max(box.y0, 0)
    ix1, iy1 = min(x1, width), min(y1, height)
    if ix1 > ix0 and iy1 > iy0:
        sub[iy0 - box.y0 : iy1 - box.y0, ix0 - box.x0 : ix1 - box.x0] = image[iy0:iy1, ix0:ix1]
    if box.side == size:
        return sub
    interpolation = cv2.INTER_AREA if box.side > size else cv2.INTER_LINEAR
    out = cv2.resize(sub, (size, size), interpolation=interpolation)
    return out.reshape(size, size, *image.shape[2:])
