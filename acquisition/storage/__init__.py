"""Frame storage: the crash-safe ring buffer of each camera on the recording volume.

Write with :class:`SessionWriter` (or one :class:`CameraWriter` per camera), read with
:class:`SessionReader` / :class:`CameraReader` (also from other processes while the
writer runs). The on-disk format is ``docs/storage.md``; ``numpy_reader`` reads it with
NumPy alone.
"""

from acquisition.storage.format import EntryKind, StorageFormatError
from acquisition.storage.reader import CameraReader, Record, RecordKind, SessionReader
from acquisition.storage.recovery import RecoveryReport
from acquisition.storage.ring_files import VolumeFull
from acquisition.storage.writer import (
    CameraSpec,
    CameraWriter,
    Commit,
    FrameMeta,
    GapKind,
    RecordingFull,
    RingConfig,
    SessionWriter,
    WriterClosed,
    WriterState,
    WriterStatus,
)

__all__ = [
    "CameraReader", "CameraSpec", "CameraWriter", "Commit", "EntryKind", "FrameMeta", "GapKind",
    "Record", "RecordKind", "RecordingFull", "RecoveryReport", "RingConfig", "SessionReader",
    "SessionWriter", "StorageFormatError", "VolumeFull", "WriterClosed", "WriterState", "WriterStatus",
]
