"""Helpers of the storage tests: small frames whose pixels name their trigger index."""

from __future__ import annotations

import time

import numpy as np

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import FrameMeta, RingConfig


def pattern(k: int, width: int = 32, height: int = 16, channels: int = 1) -> np.ndarray:
    rng = np.random.default_rng(k)
    shape = (height, width) if channels == 1 else (height, width, channels)
    return rng.integers(0, 256, shape, dtype=np.uint8)


def meta(camera: str, k: int, width: int = 32, height: int = 16, pixel_format: str = "Mono8") -> FrameMeta:
    channels = 3 if pixel_format == "RGB8" else 1
    return FrameMeta(camera, k, k + 1, 1_000_000 + k * 33_333_333, time.time_ns(), width, height,
                     pixel_format, width * channels, "complete")


def small_config(**changes) -> RingConfig:
    values = dict(mode=StorageMode.RING, encoding=Encoding.RAW, ring_bytes=256 * 64, index_entries=256,
                  block=256, sync_interval_s=60.0, direct_io=False)
    values.update(changes)
    return RingConfig(**values)
