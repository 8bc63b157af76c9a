"""A recorded session of the simulated studio, written straight to a session folder.

What a rig of simulated cameras would leave in its ring buffers, without running one:
every camera's rendered frame per trigger index through the storage writer, a gap record
where ``gaps`` says a camera missed a pulse. For offline tools (``oms infer``), their
tests and benchmarks.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Collection

import numpy as np

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import FrameMeta, GapKind, RingConfig, SessionWriter
from acquisition.studio.frame_source import RenderedFrameSource
from acquisition.studio.scene import Scene
from inference.geometry.rig import Rig

FRAME_PERIOD_NS = 33_333_333


def small_ring_config(
    frame_bytes: int, n_frames: int, encoding: Encoding = Encoding.LOSSLESS
) -> RingConfig:
    """A page-cache ring (no O_DIRECT) that holds ``n_frames`` frames of ``frame_bytes``."""
    entries = max(64, 1 << int(np.ceil(np.log2(n_frames + 1))))
    ring = max(1 << 20, 2 * n_frames * (frame_bytes + 512))
    return RingConfig(mode=StorageMode.RING, encoding=encoding, ring_bytes=ring, index_entries=entries,
                      block=256, sync_interval_s=60.0, direct_io=False)  # fmt: skip


def record_simulated_session(
    folder: pathlib.Path,
    scene: Scene,
    rig: Rig,
    *,
    config: RingConfig | None = None,
    gaps: Collection[tuple[str, int]] = (),
) -> pathlib.Path:
    """Write ``scene`` (trigger index k = scene frame k) as seen by ``rig`` (Mono8) to a new
    session folder; ``gaps`` are (camera, trigger index) missed pulses."""
    source = RenderedFrameSource(scene, rig)
    if config is None:
        config = small_ring_config(source.width * source.height, scene.n_frames)
    writer = SessionWriter.create(pathlib.Path(folder), rig.names, config)
    try:
        for k in range(scene.n_frames):
            for c, camera in enumerate(rig):
                if (camera.name, k) in gaps:
                    writer.write_gap(camera.name, k, GapKind.MISSED_PULSE, time.time_ns())
                    continue
                pixels = np.ascontiguousarray(source.frame(c, k))
                height, width = pixels.shape[:2]
                meta = FrameMeta(camera.name, k, k + 1, k * FRAME_PERIOD_NS, time.time_ns(), width, height,
                                 source.pixel_format.value, width, "complete")  # fmt: skip
                writer.write_frame(meta, pixels)
    finally:
        writer.close()
    return pathlib.Path(folder)
