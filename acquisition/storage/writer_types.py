"""What the ring writer takes and gives: its configuration, a frame's metadata, the
acknowledgement of a commit, its status, and its errors."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage.format import BLOCK, EntryKind

DEFAULT_INDEX_ENTRIES = 1 << 19  # 4.85 h at 30 Hz


class GapKind(enum.Enum):
    MISSED_PULSE = "missed_pulse"  # no exposure for this trigger index at this camera
    TRANSPORT_LOSS = "transport_loss"  # exposed, but the frame never reached the host intact


GAP_ENTRY_KINDS = {GapKind.MISSED_PULSE: EntryKind.MISSED_PULSE, GapKind.TRANSPORT_LOSS: EntryKind.TRANSPORT_LOSS}


class WriterState(enum.Enum):
    OPEN = "open"
    STOPPED_FULL = "stopped_full"  # record mode ran out of unarchived space: refuses writes
    CLOSED = "closed"


class RecordingFull(OSError):
    """Record mode: the ring holds only unarchived frames; the camera's recording stopped."""


class WriterClosed(RuntimeError):
    """A write after ``close()`` or after the camera's recording stopped."""


@dataclass(frozen=True)
class FrameMeta:
    """What the daemon knows of one frame. Pixel format and status take the values of
    ``acquisition.cameras.protocol.PixelFormat`` / ``FrameStatus`` (the enums or their values)."""

    camera: str
    trigger_index: int
    device_frame_id: int | None
    device_timestamp_ns: int | None
    host_receive_ns: int
    width: int
    height: int
    pixel_format: Any  # PixelFormat or its value, e.g. "Mono8"
    stride: int  # bytes per row as delivered (the stored payload's rows are contiguous)
    status: Any = "complete"  # FrameStatus or its value


@dataclass(frozen=True)
class Commit:
    """The acknowledgement of one committed record."""

    camera: str
    seq: int
    trigger_index: int
    kind: EntryKind
    offset: int  # logical offset in the ring (0 for gaps)
    length: int  # bytes the record occupies (0 for gaps)
    committed_ns: int  # time.monotonic_ns() at commit


@dataclass(frozen=True)
class RingConfig:
    mode: StorageMode = StorageMode.RECORD
    encoding: Encoding = Encoding.JPEG
    jpeg_quality: int = 90
    ring_bytes: int = 64 << 30  # data area per camera
    index_entries: int = DEFAULT_INDEX_ENTRIES
    block: int = BLOCK
    sync_interval_s: float = 0.5  # what a power loss can lose at most
    warn_fill: float = 0.9  # record mode: warn when this share of the ring is unarchived
    direct_io: bool = True  # O_DIRECT where the file system takes it

    def __post_init__(self) -> None:
        if not isinstance(self.mode, StorageMode):
            raise ValueError(f"mode must be a StorageMode, got {self.mode!r}")
        if not isinstance(self.encoding, Encoding):
            raise ValueError(f"encoding must be an Encoding, got {self.encoding!r}")
        if not self.sync_interval_s > 0:
            raise ValueError(f"sync_interval_s must be > 0, got {self.sync_interval_s!r}")
        if not 0 < self.warn_fill <= 1:
            raise ValueError(f"warn_fill must be within (0, 1], got {self.warn_fill!r}")


@dataclass(frozen=True)
class WriterStatus:
    camera: str
    state: WriterState
    mode: StorageMode
    encoding: Encoding
    direct_io: bool
    frames: int  # committed by this writer since it opened
    gaps: int
    next_seq: int
    synced_seq: int
    fill: float  # record mode: unarchived share of the ring; ring mode: share used
    capacity_bytes: int
    newest_trigger: int | None
    last_error: str | None


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a new session; ``None`` fields take the session's RingConfig."""

    name: str
    ring_bytes: int | None = None
    index_entries: int | None = None
