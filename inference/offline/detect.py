"""The per-trigger-index detection step: crops of every view -> one model batch -> peaks
in full-frame distorted pixels.

Where the animal is known (an ``AnimalEstimate`` from the previous pose, or from the
foreground of :mod:`.locate`), each view's crop is the live pose worker's
(``inference.workers.crop_plan.crop_window``: the paper's crop, inversely proportional
to the animal's distance, or the model's training crop around the projected landmarks);
a camera that cannot see the animal gets no crop. Where it is not known and the
foreground found nothing, the coarse pass tiles each frame with half-overlapping crops of
the size the animal would have at the studio's centre (:func:`search_tiles`) and keeps,
per view, the tile whose landmarks are most confident.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from acquisition.cameras.protocol import PixelFormat
from inference.geometry.camera import Camera
from inference.geometry.skeleton import MACAQUE
from inference.model import CropBox, PoseModel, crop_frame
from inference.model.crops import crop_image
from inference.workers.crop_plan import MIN_DEPTH_M, MIN_SIDE_PX, AnimalEstimate, crop_window

__all__ = [
    "AnimalEstimate",
    "Detector",
    "ModelDetector",
    "ViewFrame",
    "crop_view",
    "crop_window",
    "search_tiles",
]

SEARCH_EXTENT_M = 0.7  # a macaque's larger extent, for the coarse pass's tiles
MAX_BATCH = (
    256  # crops a model run, so that a 62-camera coarse pass does not take GPU memory at once
)


@dataclass(frozen=True)
class ViewFrame:
    """One view's frame of a trigger index: its calibrated camera, pixels and format."""

    camera: Camera
    pixels: np.ndarray
    pixel_format: PixelFormat
    trigger_index: int


class Detector(Protocol):
    """What ``oms infer`` calls per trigger index."""

    def detect(
        self, views: Sequence[ViewFrame | None], estimate: AnimalEstimate | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(points2d (V, J, 2) full-frame distorted pixels, NaN = none; confidence (V, J))
        of ``views`` (None: the camera has no frame at this index)."""
        ...


def whole_frame_box(width: int, height: int) -> CropBox:
    """The square around the whole frame (centred; the margins are black)."""
    side = max(width, height)
    return CropBox((width - side) // 2, (height - side) // 2, side)


def search_tiles(camera: Camera, studio_centre: np.ndarray, crop_scale: float,
                 extent_m: float = SEARCH_EXTENT_M) -> list[CropBox]:  # fmt: skip
    """Half-overlapping square crops covering ``camera``'s image, each of the side an animal
    of ``extent_m`` would need at the depth of ``studio_centre`` (the whole frame where that
    depth is unknown or the tile would be larger than the frame)."""
    width, height = camera.size
    depth = float(camera.world_to_camera(np.asarray(studio_centre, dtype=np.float64)[None])[0][2])
    if not depth > MIN_DEPTH_M:
        return [whole_frame_box(width, height)]
    side = max(MIN_SIDE_PX, round(crop_scale * camera.focal * extent_m / depth))
    if side >= max(width, height):
        return [whole_frame_box(width, height)]
    step = max(1, side // 2)

    def starts(length: int) -> list[int]:
        if side >= length:
            return [(length - side) // 2]
        last = length - side
        return sorted({*range(0, last, step), last})

    return [CropBox(x0, y0, side) for y0 in starts(height) for x0 in starts(width)]


def crop_view(view: ViewFrame, box: CropBox, size: int) -> np.ndarray:
    """(size, size, 3) uint8 RGB crop of a view, as ``crop_frame`` makes it; a Mono8 frame
    is cropped first and replicated after (the same pixels, without a 3-channel copy of
    the whole frame per crop)."""
    if view.pixel_format is PixelFormat.MONO8:
        return np.repeat(crop_image(view.pixels, box, size)[..., None], 3, axis=-1)
    return crop_frame(view.pixels, view.pixel_format, box, size)


class ModelDetector:
    """:class:`Detector` of an ONNX pose model: every crop of an index in one batch."""

    def __init__(self, model: PoseModel) -> None:
        self.model = model
        self.views_run = 0

    def detect(
        self, views: Sequence[ViewFrame | None], estimate: AnimalEstimate | None
    ) -> tuple[np.ndarray, np.ndarray]:
        n_landmarks = MACAQUE.n_landmarks
        points = np.full((len(views), n_landmarks, 2), np.nan)
        confidence = np.zeros((len(views), n_landmarks))
        size, crop_scale = self.model.input_size, self.model.contract.crop_scale
        present = [v for v in views if v is not None]
        if not present:
            return points, confidence
        studio_centre = np.mean([v.camera.center for v in present], axis=0)
        crops, boxes, owners = [], [], []
        for v, view in enumerate(views):
            if view is None:
                continue
            if estimate is None:
                view_boxes = search_tiles(view.camera, studio_centre, crop_scale)
            else:
                box = crop_window(view.camera, estimate, crop_scale)
                view_boxes = [] if box is None else [box]
            for box in view_boxes:
                crops.append(crop_view(view, box, size))
                boxes.append(box)
                owners.append(v)
        if not crops:
            return points, confidence
        crop_points, crop_confidence = [], []
        for lo in range(0, len(crops), MAX_BATCH):
            p, c = self.model.predict_crops(np.stack(crops[lo : lo + MAX_BATCH]))
            crop_points.append(p)
            crop_confidence.append(c)
        all_points, all_confidence = np.concatenate(crop_points), np.concatenate(crop_confidence)
        self.views_run += len(crops)
        best = np.full(len(views), -1.0)
        for box, v, p, c in zip(boxes, owners, all_points, all_confidence, strict=True):
            score = float(np.mean(c))  # a tile's score: how sure the model is of its landmarks
            if score > best[v]:
                best[v] = score
                points[v] = box.to_frame(p, size)
                confidence[v] = c
        return points, confidence
