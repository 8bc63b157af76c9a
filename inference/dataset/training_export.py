"""Labels to a pose-model training set in the model's on-disk format (docs/model.md).

Each labelled (frame, camera) becomes one square crop: the box around its visible labels
(``crop_scale`` times their extent, the model's convention), resized to ``crop_size``;
with ``augment`` the nine augmentations of each crop follow it. Only the frame's visible
labels are trained on (``visible``); the rest keep their positions with visible False.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from inference.dataset.augmentation import AUGMENTATIONS, augment
from inference.dataset.frames import FrameReader
from inference.dataset.propagation import Labels
from inference.model.crops import box_around, crop_image
from inference.model.training_set import CropBatch, write_training_set

MIN_VISIBLE = 2  # a crop box needs an extent


def _rgb(image: np.ndarray) -> np.ndarray:
    return np.repeat(image[..., None], 3, axis=-1) if image.ndim == 2 else image


def _batches(labels: Labels, frames: FrameReader, crop_size: int, crop_scale: float,
             augment_crops: bool, shard_size: int) -> Iterator[CropBatch]:  # fmt: skip
    images, points, visible = [], [], []
    for i in range(len(labels.frames)):
        seen = labels.visible[i]
        if seen.sum() < MIN_VISIBLE:
            continue
        box = box_around(labels.points[i][seen], crop_scale)
        crop = _rgb(
            crop_image(frames.frame(labels.cameras[i], int(labels.frames[i])), box, crop_size)
        )
        pts = np.where(np.isfinite(labels.points[i]), box.to_crop(labels.points[i], crop_size), 0.0)
        variants = [(crop, pts, seen)]
        if augment_crops:
            variants += [augment(crop, pts, seen, name) for name in AUGMENTATIONS]
        for image, p, v in variants:
            images.append(image)
            points.append(p)
            visible.append(v)
        if len(images) >= shard_size:
            yield CropBatch(np.stack(images), np.array(points, np.float32), np.array(visible, bool))
            images, points, visible = [], [], []
    if images:
        yield CropBatch(np.stack(images), np.array(points, np.float32), np.array(visible, bool))


def write_label_training_set(
    directory: Path, labels: Labels, frames: FrameReader, *, crop_size: int = 128,
    crop_scale: float = 1.3, augment_crops: bool = True, shard_size: int = 512,
    source: dict | None = None,
) -> dict:  # fmt: skip
    """Write the training set (shards, then manifest.json); returns the manifest."""
    if crop_size < 8 or crop_size % 8:
        raise ValueError(f"crop_size must be a multiple of 8 and >= 8, got {crop_size!r}")
    provenance = {"generator": "oms dataset export", "labels": len(labels.frames),
                  "annotated_landmarks": int(labels.annotated.sum()), "augmented": bool(augment_crops),
                  "crop_scale": crop_scale, **(source or {})}  # fmt: skip
    try:
        return write_training_set(
            Path(directory),
            _batches(labels, frames, crop_size, crop_scale, augment_crops, shard_size),
            provenance,
        )
    except ValueError as exc:
        if "at least one shard" in str(exc):
            raise ValueError(
                f"no label has {MIN_VISIBLE} visible landmarks; nothing to write"
            ) from None
        raise


__all__ = ["write_label_training_set"]
