"""Ground-truth overlays: the skeleton and landmarks drawn over a rendered frame."""

from __future__ import annotations

import cv2
import numpy as np

from acquisition.cameras.protocol import PixelFormat
from inference.geometry.skeleton import MACAQUE

# BGR colours per animal; visible landmarks filled, occluded ones hollow.
ANIMAL_BGR = ((60, 220, 60), (230, 160, 40))
OCCLUDED_BGR = (40, 40, 230)


def to_bgr(image: np.ndarray, pixel_format: PixelFormat) -> np.ndarray:
    """A rendered frame as an 8-bit BGR image (for cv2 drawing and writing)."""
    if pixel_format is PixelFormat.RGB8:
        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if pixel_format is PixelFormat.BAYER_RG8:
        # OpenCV names Bayer patterns by the second row: GenICam RG is its BG.
        return cv2.cvtColor(image, cv2.COLOR_BayerBG2BGR)
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)


def draw_overlay(bgr: np.ndarray, points2d: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Draw animals' landmarks (A, 13, 2) px with visibility (A, 13) onto a BGR image (in place)."""
    scale = max(1, round(bgr.shape[1] / 640))
    for animal, (points, seen) in enumerate(zip(points2d, visible, strict=True)):
        colour = ANIMAL_BGR[animal % len(ANIMAL_BGR)]
        finite = np.all(np.isfinite(points), axis=-1) & (np.abs(points) < 1e5).all(axis=-1)
        pixel = np.rint(points * 16).astype(np.int64) if finite.any() else None
        for parent, child in MACAQUE.edges:
            if finite[parent] and finite[child]:
                both = bool(seen[parent] and seen[child])
                cv2.line(
                    bgr,
                    tuple(map(int, pixel[parent])),
                    tuple(map(int, pixel[child])),
                    colour if both else (150, 150, 150),
                    scale,
                    cv2.LINE_AA,
                    shift=4,
                )
        for j in np.flatnonzero(finite):
            centre = tuple(map(int, pixel[j]))
            if seen[j]:
                cv2.circle(bgr, centre, 3 * scale * 16, colour, -1, cv2.LINE_AA, shift=4)
            else:
                cv2.circle(bgr, centre, 3 * scale * 16, OCCLUDED_BGR, scale, cv2.LINE_AA, shift=4)
    return bgr
