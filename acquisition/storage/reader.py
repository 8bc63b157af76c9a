"""Reading a camera's ring while it is written (or after): one :class:`Record` type.

``CameraReader.read(k)`` costs one index-entry look-up and one ``pread``; it never
takes a lock the writer waits on. What it returns is a frame, a missed-pulse or
transport-loss gap, "not yet written", "overwritten" (ring mode, or the index slot now
holds a newer trigger index) or "corrupt" (the record is there but fails its checksum).
"""

from __future__ import annotations

import enum
import pathlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from acquisition.storage.checksum import payload_checksum
from acquisition.storage.codecs import decode
from acquisition.storage.format import (
    NONE_I64,
    PIXEL_FORMAT_CODES,
    STATUS_CODES,
    EncodingCode,
    EntryKind,
    Layout,
    StorageFormatError,
    UnknownCamera,
    checked,
)
from acquisition.storage.recovery import valid_entries
from acquisition.storage.ring_files import RingFiles
from acquisition.storage.session_folder import camera_folder, read_manifest
from acquisition.storage.writer import expected_shape

PIXEL_FORMATS = {v: k for k, v in PIXEL_FORMAT_CODES.items()}
STATUSES = {v: k for k, v in STATUS_CODES.items()}
ENCODING_NAMES = {EncodingCode.RAW: "raw", EncodingCode.JPEG: "jpeg", EncodingCode.ZSTD_ROWDELTA: "lossless"}


class RecordKind(enum.Enum):
    FRAME = "frame"
    MISSED_PULSE = "missed_pulse"
    TRANSPORT_LOSS = "transport_loss"
    NOT_WRITTEN = "not_written"
    OVERWRITTEN = "overwritten"
    CORRUPT = "corrupt"


ENTRY_RECORD_KINDS = {
    EntryKind.FRAME: RecordKind.FRAME,
    EntryKind.MISSED_PULSE: RecordKind.MISSED_PULSE,
    EntryKind.TRANSPORT_LOSS: RecordKind.TRANSPORT_LOSS,
}
GAP_KINDS = frozenset({RecordKind.MISSED_PULSE, RecordKind.TRANSPORT_LOSS})


def _optional(x: int) -> int | None:
    return None if x == NONE_I64 else x


@dataclass(frozen=True)
class Record:
    """One trigger index of one camera. Frame fields are None unless ``kind`` is FRAME
    (gaps carry ``seq`` and ``host_receive_ns``); ``payload`` is the stored bytes."""

    camera: str
    trigger_index: int
    kind: RecordKind
    seq: int | None = None
    device_frame_id: int | None = None
    device_timestamp_ns: int | None = None
    host_receive_ns: int | None = None
    width: int | None = None
    height: int | None = None
    pixel_format: str | None = None
    stride: int | None = None
    encoding: str | None = None
    status: str | None = None
    filter_rows: int = 0
    payload: bytes | None = None
    detail: str = ""  # why a record is CORRUPT or OVERWRITTEN

    @property
    def is_gap(self) -> bool:
        return self.kind in GAP_KINDS

    def image(self) -> np.ndarray:
        """Decoded uint8 pixels: (H, W), (H, W, 3), or (N,) packed 12-bit bytes."""
        if self.kind is not RecordKind.FRAME or self.payload is None:
            raise ValueError(f"camera {self.camera} trigger index {self.trigger_index}: no frame ({self.kind.value})")
        code = {v: k for k, v in ENCODING_NAMES.items()}[self.encoding]
        shape = expected_shape(self.pixel_format, self.width, self.height)
        return decode(self.payload, code, shape, self.filter_rows)


class CameraReader:
    """Read one camera's files; safe to use while a writer in another process writes."""

    def __init__(self, folder: pathlib.Path) -> None:
        self.files = RingFiles(folder)
        self.camera = self.files.camera

    @property
    def index_entries(self) -> int:
        return self.files.index_entries

    def newest_trigger(self) -> int | None:
        """The newest trigger index the writer has committed (a hint of its live counters)."""
        value = int(self.files.live["newest_trigger"][0])
        return None if self.files.live["next_seq"][0] <= 1 else value

    def read(self, trigger_index: int, *, payload: bool = True, verify: bool = True) -> Record:
        if isinstance(trigger_index, bool) or not isinstance(trigger_index, int | np.integer) or trigger_index < 0:
            raise ValueError(f"trigger index must be an integer >= 0, got {trigger_index!r}")
        k = int(trigger_index)
        slot = k % self.files.index_entries
        entry = self.files.entries[slot : slot + 1].copy()  # one copy, then checked: never torn
        if entry["seq"][0] == 0 or entry["check"][0] != checked(entry)[0]:
            return Record(self.camera, k, RecordKind.NOT_WRITTEN)
        held = int(entry["trigger_index"][0])
        if held != k:
            if held > k:
                return Record(self.camera, k, RecordKind.OVERWRITTEN,
                              detail=f"index slot now holds trigger index {held}")
            return Record(self.camera, k, RecordKind.NOT_WRITTEN)
        return self._from_entry(entry[0], payload=payload, verify=verify)

    def _from_entry(self, entry: np.void, *, payload: bool, verify: bool) -> Record:
        k = int(entry["trigger_index"])
        raw_kind = int(entry["kind"])
        kind = ENTRY_RECORD_KINDS.get(EntryKind(raw_kind)) if raw_kind in iter(EntryKind) else None
        seq = int(entry["seq"])
        if kind is None:
            return Record(self.camera, k, RecordKind.CORRUPT, seq, detail=f"unknown entry kind {int(entry['kind'])}")
        if kind is not RecordKind.FRAME:
            return Record(self.camera, k, kind, seq, host_receive_ns=int(entry["host_receive_ns"]))
        offset, length = int(entry["offset"]), int(entry["length"])
        read = self.files.read_record(offset, length, payload=payload)
        if self.overwritten(offset):
            return Record(self.camera, k, RecordKind.OVERWRITTEN, seq, detail="the ring has wrapped over it")
        header = read.header
        if header is None or int(header["seq"]) != seq or int(header["trigger_index"]) != k:
            return Record(self.camera, k, RecordKind.CORRUPT, seq, detail="record header missing or not this record's")
        if payload and read.payload is None:
            return Record(self.camera, k, RecordKind.CORRUPT, seq, detail="payload cut short")
        if payload and verify and payload_checksum(read.payload) != int(header["payload_xxh3"]):
            if self.overwritten(offset):
                return Record(self.camera, k, RecordKind.OVERWRITTEN, seq, detail="the ring has wrapped over it")
            return Record(self.camera, k, RecordKind.CORRUPT, seq, detail="payload checksum mismatch")
        return Record(
            self.camera, k, RecordKind.FRAME, seq,
            device_frame_id=_optional(int(header["device_frame_id"])),
            device_timestamp_ns=_optional(int(header["device_timestamp_ns"])),
            host_receive_ns=int(header["host_receive_ns"]),
            width=int(header["width"]), height=int(header["height"]),
            pixel_format=PIXEL_FORMATS.get(int(header["pixel_format"]), f"unknown({int(header['pixel_format'])})"),
            stride=int(header["stride"]),
            encoding=ENCODING_NAMES[EncodingCode(int(header["encoding"]))],
            status=STATUSES.get(int(header["status"]), "unknown"),
            filter_rows=int(header["filter_rows"]),
            payload=read.payload,
        )

    def overwritten(self, offset: int) -> bool:
        if self.files.layout is not Layout.RING:
            return False
        return offset < int(self.files.live["head"][0]) - self.files.capacity_bytes

    def wait_for(self, trigger_index: int, timeout_s: float, *, poll_s: float = 0.001) -> Record:
        """``read`` until the record is no longer NOT_WRITTEN or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            record = self.read(trigger_index)
            if record.kind is not RecordKind.NOT_WRITTEN or time.monotonic() >= deadline:
                return record
            time.sleep(poll_s)

    def committed_entries(self) -> np.ndarray:
        """Every valid index entry, in commit (seq) order: a snapshot."""
        entries = np.array(self.files.entries)
        valid, _ = valid_entries(entries)
        chosen = entries[valid]
        return chosen[np.argsort(chosen["seq"], kind="stable")]

    def trigger_indices(self) -> np.ndarray:
        """Sorted trigger indices that hold a record (frame or gap)."""
        return np.sort(self.committed_entries()["trigger_index"])

    def records(self, *, payload: bool = True, verify: bool = True) -> Iterator[Record]:
        """Every record the index holds, by trigger index."""
        entries = self.committed_entries()
        for entry in entries[np.argsort(entries["trigger_index"], kind="stable")]:
            yield self._from_entry(entry, payload=payload, verify=verify)

    def close(self) -> None:
        self.files.close()

    def __enter__(self) -> CameraReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SessionReader:
    """Every camera of a session folder."""

    def __init__(self, folder: pathlib.Path, cameras: Sequence[str] | None = None) -> None:
        self.folder = pathlib.Path(folder)
        self.manifest = read_manifest(self.folder)
        names = list(self.manifest.cameras if cameras is None else cameras)
        unknown = [n for n in names if n not in self.manifest.cameras]
        if unknown:
            raise UnknownCamera(
                f"{self.folder}: no camera named {', '.join(map(repr, unknown))} "
                f"(the session has {', '.join(self.manifest.cameras)})"
            )
        self.cameras: dict[str, CameraReader] = {}
        try:
            for name in names:
                self.cameras[name] = CameraReader(camera_folder(self.folder, name))
        except BaseException:
            self.close()
            raise
        for name, reader in self.cameras.items():
            if reader.files.session_id != self.manifest.session_id:
                self.close()
                raise StorageFormatError(f"{reader.files.data_path}: belongs to another session than {self.folder / 'manifest.json'}")
            if reader.camera != name:
                self.close()
                raise StorageFormatError(f"{reader.files.data_path}: holds camera {reader.camera!r}, expected {name!r}")

    def camera(self, name: str) -> CameraReader:
        try:
            return self.cameras[name]
        except KeyError:
            raise UnknownCamera(f"{self.folder}: no camera named {name!r} (it has {', '.join(self.cameras)})") from None

    def read(self, camera: str, trigger_index: int) -> Record:
        return self.camera(camera).read(trigger_index)

    def close(self) -> None:
        for reader in self.cameras.values():
            reader.close()

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
