"""A pose-model training set on disk: ``.npz`` shards of crops plus a JSON manifest.

The format (versioned; specified in ``docs/model.md``), readable with NumPy alone::

    DIR/manifest.json   {"format": "oms-pose-crops", "version": 1, "crop_size": S,
                         "landmarks": [13 names], "shards": [{"file": ..., "count": n}],
                         "source": {...free-form provenance...}}
    DIR/<shard>.npz     images  (n, S, S, 3) uint8, RGB
                        points  (n, 13, 2) float32, crop pixels (pixel centres, top-left = 0, 0)
                        visible (n, 13) bool, the landmark is seen in this crop

Readers ignore unknown manifest keys and unknown arrays in a shard.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inference.geometry.skeleton import MACAQUE

FORMAT = "oms-pose-crops"
VERSION = 1
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class CropBatch:
    """``images`` (n, S, S, 3) uint8 RGB, ``points`` (n, 13, 2) float32, ``visible`` (n, 13)."""

    images: np.ndarray
    points: np.ndarray
    visible: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.images)
        if self.images.ndim != 4 or self.images.shape[3] != 3 or self.images.dtype != np.uint8:
            raise ValueError(
                f"images must be (n, S, S, 3) uint8, got {self.images.shape} {self.images.dtype}"
            )
        if self.images.shape[1] != self.images.shape[2]:
            raise ValueError(f"crops must be square, got {self.images.shape[1:3]}")
        if self.points.shape != (n, MACAQUE.n_landmarks, 2):
            raise ValueError(f"points must be ({n}, 13, 2), got {self.points.shape}")
        if self.visible.shape != (n, MACAQUE.n_landmarks):
            raise ValueError(f"visible must be ({n}, 13), got {self.visible.shape}")


def write_training_set(
    directory: Path, batches: Iterable[CropBatch], source: dict | None = None
) -> dict:
    """Write shards and the manifest (last, so a half-written set has none); returns it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    shards, crop_size = [], None
    for i, batch in enumerate(batches):
        size = batch.images.shape[1]
        if crop_size not in (None, size):
            raise ValueError(f"every shard must have one crop size, got {size} after {crop_size}")
        crop_size = size
        name = f"shard-{i:05d}.npz"
        np.savez(
            directory / name,
            images=batch.images,
            points=batch.points.astype(np.float32),
            visible=batch.visible.astype(bool),
        )
        shards.append({"file": name, "count": len(batch.images)})
    if crop_size is None:
        raise ValueError("a training set needs at least one shard")
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "crop_size": crop_size,
        "landmarks": list(MACAQUE.landmarks),
        "shards": shards,
        "source": source or {},
    }
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def read_manifest(directory: Path) -> dict:
    """The validated manifest of a training set; errors name the file and the field."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise ValueError(f"{path}: no training-set manifest (expected {MANIFEST} in {directory})")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: format must be {FORMAT!r}, got {manifest.get('format')!r}")
    if manifest.get("version") != VERSION:
        raise ValueError(f"{path}: version must be {VERSION}, got {manifest.get('version')!r}")
    if manifest.get("landmarks") != list(MACAQUE.landmarks):
        raise ValueError(
            f"{path}: landmarks must be {list(MACAQUE.landmarks)}, got {manifest.get('landmarks')!r}"
        )
    size = manifest.get("crop_size")
    if isinstance(size, bool) or not isinstance(size, int) or size < 8:
        raise ValueError(f"{path}: crop_size must be an integer >= 8, got {size!r}")
    shards = manifest.get("shards")
    if not isinstance(shards, list) or not shards:
        raise ValueError(f"{path}: shards must be a non-empty list, got {shards!r}")
    for i, shard in enumerate(shards):
        if not isinstance(shard, dict) or not isinstance(shard.get("file"), str):
            raise ValueError(f"{path}: shards[{i}].file must be a file name, got {shard!r}")
        if not (Path(directory) / shard["file"]).is_file():
            raise ValueError(f"{path}: shards[{i}].file {shard['file']!r} does not exist")
    return manifest


def load_training_set(directory: Path) -> tuple[dict, CropBatch]:
    """The manifest and every crop of a training set, in memory."""
    manifest = read_manifest(directory)
    parts = []
    for i, shard in enumerate(manifest["shards"]):
        with np.load(Path(directory) / shard["file"]) as data:
            missing = {"images", "points", "visible"} - set(data.files)
            if missing:
                raise ValueError(f"{shard['file']}: missing arrays {sorted(missing)}")
            batch = CropBatch(data["images"], data["points"], data["visible"])
        if batch.images.shape[1] != manifest["crop_size"]:
            raise ValueError(
                f"{shard['file']}: crops are {batch.images.shape[1]} px, the manifest says "
                f"crop_size {manifest['crop_size']} (shards[{i}])"
            )
        parts.append(batch)
    return manifest, CropBatch(
        np.concatenate([p.images for p in parts]),
        np.concatenate([p.points for p in parts]),
        np.concatenate([p.visible for p in parts]),
    )
