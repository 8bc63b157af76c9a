"""The paper's nine affine augmentations of a labelled crop.

Rotations by +30 and -30 degrees about the crop centre; shifts by 20 % of the side to the
left, right, up and down; scalings by 0.9 and 1.1 about the centre; and a horizontal
flip, which also exchanges the left and right labels (the skeleton's symmetric pairs):
the mirrored animal's left limbs are the original's right ones. A landmark pushed out of
the crop becomes not visible; the uncovered border is black, as outside a frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from inference.geometry.skeleton import MACAQUE, Skeleton

AUGMENTATIONS = ("rotate+30", "rotate-30", "shift_left", "shift_right", "shift_up",
                 "shift_down", "scale0.9", "scale1.1", "flip")  # fmt: skip
SHIFT_FRACTION = 0.2


def augmentation_matrix(name: str, size: int) -> np.ndarray:
    """The 2 x 3 affine map of crop pixels (pixel-centre convention) for ``name``."""
    c = (size - 1) / 2.0
    if name.startswith("rotate"):
        return cv2.getRotationMatrix2D((c, c), float(name[len("rotate") :]), 1.0)
    if name.startswith("scale"):
        return cv2.getRotationMatrix2D((c, c), 0.0, float(name[len("scale") :]))
    shift = SHIFT_FRACTION * size
    moves = {
        "shift_left": (-shift, 0),
        "shift_right": (shift, 0),
        "shift_up": (0, -shift),
        "shift_down": (0, shift),
    }
    if name in moves:
        dx, dy = moves[name]
        return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    if name == "flip":
        return np.array([[-1.0, 0.0, size - 1.0], [0.0, 1.0, 0.0]])
    raise ValueError(f"unknown augmentation {name!r}; expected one of {', '.join(AUGMENTATIONS)}")


def augment(
    image: np.ndarray, points: np.ndarray, visible: np.ndarray, name: str,
    skeleton: Skeleton = MACAQUE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(image, points (J, 2), visible (J,)) of a square crop after augmentation ``name``."""
    size = image.shape[0]
    if image.shape[1] != size:
        raise ValueError(f"augmentation needs a square crop, got {image.shape[:2]}")
    m = augmentation_matrix(name, size)
    out = cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR, borderValue=0)
    out = out.reshape(image.shape)
    moved = np.asarray(points, dtype=np.float64) @ m[:, :2].T + m[:, 2]
    seen = np.asarray(visible, dtype=bool) & np.all((moved >= -0.5) & (moved < size - 0.5), axis=1)
    if name == "flip":
        order = skeleton.swap_permutation
        moved, seen = moved[order], seen[order]
    return out, moved, seen
