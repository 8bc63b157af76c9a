"""What a run of grabbed frames says about a camera: rate, losses, timestamp jitter.

``oms cameras check`` and the grab benchmark record (frame id, device timestamp, host
receive time, status) per frame and summarise them here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from acquisition.cameras.frame_ids import count_lost
from acquisition.cameras.protocol import Frame, FrameStatus


@dataclass(frozen=True)
class FrameRecord:
    frame_id: int
    device_timestamp_ns: int | None
    host_receive_ns: int
    status: FrameStatus

    @classmethod
    def of(cls, frame: Frame) -> FrameRecord:
        return cls(frame.frame_id, frame.device_timestamp_ns, frame.host_receive_ns, frame.status)


@dataclass(frozen=True)
class GrabSummary:
    frames: int
    fps: float  # from host receive times, first to last frame
    lost: int  # frame ids never delivered
    incomplete: int  # delivered with status other than COMPLETE
    device_jitter_us: float | None  # std of device timestamp intervals; None without timestamps
    host_jitter_us: float  # std of host receive intervals


def summarize(records: Sequence[FrameRecord]) -> GrabSummary:
    """Summarise frames in delivery order; needs at least two frames."""
    if len(records) < 2:
        raise ValueError(f"a grab summary needs at least 2 frames, got {len(records)}")
    lost = count_lost([r.frame_id for r in records])  # late (out-of-order) frames are not lost
    incomplete = sum(r.status is not FrameStatus.COMPLETE for r in records)
    host = np.array([r.host_receive_ns for r in records], dtype=np.int64)
    span_s = (host[-1] - host[0]) / 1e9
    fps = (len(records) - 1) / span_s if span_s > 0 else float("inf")
    host_jitter_us = float(np.diff(host).std() / 1e3)
    stamps = [r.device_timestamp_ns for r in records]
    device_jitter_us = None
    if all(s is not None for s in stamps):
        device_jitter_us = float(np.diff(np.array(stamps, dtype=np.int64)).std() / 1e3)
    return GrabSummary(len(records), fps, lost, incomplete, device_jitter_us, host_jitter_us)
