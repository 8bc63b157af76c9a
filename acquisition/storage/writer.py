"""The ring-buffer writer: one per camera (``CameraWriter``) or per session (``SessionWriter``).

Called from the daemon's encode-pool threads: ``write_frame`` encodes and checksums in
the calling thread, then commits under the camera's lock (record write, then its index
entry, then the live counters). A returned :class:`Commit` is the acknowledgement: the
record is intact after a ``kill -9`` of the writer from then on, and after a power loss
once ``synced_seq`` has passed its seq (``wait_durable``); a background thread syncs
every ``sync_interval_s``. Gap records (missed pulse, transport loss) are the caller's
to write, one per trigger index.
"""

from __future__ import annotations

import errno
import json
import logging
import mmap
import os
import pathlib
import struct
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from acquisition.rig_model import StorageMode
from acquisition.storage.checksum import payload_checksum
from acquisition.storage.codecs import Encoder
from acquisition.storage.format import (
    BLOCK,
    ENTRY_BYTES,
    ENTRY_DTYPE,
    LIVE_DTYPE,
    PIXEL_FORMAT_CODES,
    STATUS_CODES,
    EntryKind,
    encode_name,
    round_up,
)
from acquisition.storage.frame_records import (
    ENCODING_CODES,
    as_i64,
    enum_value,
    expected_shape,
    frame_header_fields,
    pack_entry,
    pack_frame_header,
    page_aligned_empty,
    read_entry,
    stored_stride,
)
from acquisition.storage.recovery import RecoveryReport, recover
from acquisition.storage.ring_files import RingFiles, VolumeFull, create_files, mount_point
from acquisition.storage.ring_sync import RingSyncer
from acquisition.storage.session_folder import (
    RECOVERY_LOG,
    camera_folder,
    new_manifest,
    read_archive_mark,
    read_manifest,
    write_json_atomically,
)
from acquisition.storage.writer_types import (
    GAP_ENTRY_KINDS,
    CameraSpec,
    Commit,
    FrameMeta,
    GapKind,
    RecordingFull,
    RingConfig,
    WriterClosed,
    WriterState,
    WriterStatus,
)

log = logging.getLogger(__name__)

# The live counters the writer updates on every commit: byte offsets in LIVE_DTYPE.
_U8, _I8 = struct.Struct("<Q"), struct.Struct("<q")
_LIVE_NEXT_SEQ, _LIVE_HEAD, _LIVE_NEWEST = (LIVE_DTYPE.fields[k][1] for k in ("next_seq", "head", "newest_trigger"))


class CameraWriter:
    """The writer of one camera's ring. Use :meth:`create` or :meth:`open` (after a crash)."""

    def __init__(self, session: pathlib.Path, camera: str, config: RingConfig, files: RingFiles,
                 recovery: RecoveryReport) -> None:
        self.session = pathlib.Path(session)
        self.camera = camera
        self.config = config
        self.files = files
        self.recovery = recovery
        self._name = encode_name(camera)
        self._session_bytes = files.session_id.bytes
        self._encoding = ENCODING_CODES[config.encoding]
        self._lock = threading.Lock()
        self._local = threading.local()
        self._state = WriterState.OPEN
        self._last_error: str | None = None
        self._next_seq = recovery.next_seq
        self._head = recovery.head
        self._newest = recovery.newest_trigger
        self._frames = 0
        self._gaps = 0
        self._warned = False
        self._mark = read_archive_mark(files.folder)
        self._mark_checked = time.monotonic()
        self._buffer = mmap.mmap(-1, 2 * BLOCK)  # staging buffer of unaligned payloads (O_DIRECT)
        self._header_block = mmap.mmap(-1, BLOCK)  # page-aligned: the header block of every record
        self._zeros = mmap.mmap(-1, BLOCK)  # padding source
        self._fd, self.direct_io = self._open_data_fd()
        # Byte views of the mmapped index and live counters: entries and counters are packed
        # straight into them (released before the files close).
        self._index = memoryview(files.entries.view(np.uint8))
        self._live = memoryview(files.live.view(np.uint8))
        live = files.live
        live["next_seq"], live["head"], live["writer_pid"] = self._next_seq, self._head, os.getpid()
        live["newest_trigger"] = as_i64(self._newest)
        self._syncer = RingSyncer(camera, files, config.sync_interval_s, self._sync_point, self._sync_failed)
        self.sync()  # the recovered state is the first sync point
        self._syncer.start()

    # --- opening ---------------------------------------------------------------------
    @classmethod
    def create(cls, session: pathlib.Path, camera: str, session_id: uuid.UUID,
               config: RingConfig) -> CameraWriter:
        folder = camera_folder(session, camera)
        if folder.exists():
            raise FileExistsError(f"{folder}: exists already (a session's recorded data is never replaced)")
        create_files(folder, camera, session_id, capacity_bytes=config.ring_bytes,
                     index_entries=config.index_entries, block=config.block)
        files = RingFiles(folder, writable=True)
        return cls(session, camera, config, files, recover(files))

    @classmethod
    def open(cls, session: pathlib.Path, camera: str, config: RingConfig) -> CameraWriter:
        """Reopen after a stop or a crash: recover, drop torn records, log the report."""
        files = RingFiles(camera_folder(session, camera), writable=True)
        try:
            report = recover(files)
            for slot in report.dropped_slots:
                files.entries[slot] = np.zeros((), ENTRY_DTYPE)
            with open(files.folder / RECOVERY_LOG, "a", encoding="utf-8") as handle:
                handle.write(json.dumps({"reopened_ns": time.time_ns(), **report.as_dict()}) + "\n")
        except BaseException:
            files.close()
            raise
        (log.info if report.clean else log.warning)("ring reopened: %s", report.summary())
        return cls(session, camera, config, files, report)

    def _open_data_fd(self) -> tuple[int, bool]:
        if self.config.direct_io and self.files.block % BLOCK == 0 and hasattr(os, "O_DIRECT"):
            try:
                fd = os.open(self.files.data_path, os.O_WRONLY | os.O_DIRECT)
            except OSError as exc:
                if exc.errno != errno.EINVAL:
                    raise
            else:
                try:  # some file systems open with O_DIRECT and refuse the write: probe
                    header = os.pread(self.files.data_fd, BLOCK, 0)
                    self._ensure_buffer(BLOCK)
                    self._buffer[:BLOCK] = header
                    os.pwrite(fd, memoryview(self._buffer)[:BLOCK], 0)
                    return fd, True
                except OSError as exc:
                    os.close(fd)
                    if exc.errno != errno.EINVAL:
                        raise
            log.warning("O_DIRECT is not supported on volume %s: camera %s writes through the page cache",
                        mount_point(self.files.folder), self.camera)
        return os.open(self.files.data_path, os.O_WRONLY), False

    def _ensure_buffer(self, size: int) -> None:
        if len(self._buffer) < size:
            self._buffer.close()
            self._buffer = mmap.mmap(-1, round_up(size, 1 << 20))

    # --- writing ---------------------------------------------------------------------
    def _encoder(self) -> Encoder:
        encoder = getattr(self._local, "encoder", None)
        if encoder is None:
            encoder = self._local.encoder = Encoder(self._encoding, jpeg_quality=self.config.jpeg_quality)
        return encoder

    def write_frame(self, meta: FrameMeta, image: np.ndarray) -> Commit:
        """Encode, checksum and commit one frame; thread-safe. Raises ValueError on bad
        metadata, RecordingFull when record mode has no unarchived space left."""
        pixel_format = enum_value(meta.pixel_format)
        status = enum_value(meta.status)
        self._check_meta(meta, pixel_format, status, image)
        payload, rows = self._encoder().encode(image, pixel_format)
        checksum = payload_checksum(payload)
        fields = frame_header_fields(meta, pixel_format, status, self._encoding, rows, len(payload), checksum,
                                     self._session_bytes, self._name)
        return self._commit(int(meta.trigger_index), EntryKind.FRAME, int(meta.host_receive_ns), fields, payload,
                            checksum)

    def write_gap(self, trigger_index: int, kind: GapKind, host_receive_ns: int) -> Commit:
        """Record that ``trigger_index`` has no frame at this camera, and why."""
        if not isinstance(kind, GapKind):
            raise ValueError(f"gap kind must be a GapKind, got {kind!r}")
        self._check_trigger(trigger_index)
        return self._commit(int(trigger_index), GAP_ENTRY_KINDS[kind], int(host_receive_ns), None, b"", 0)

    def _check_trigger(self, trigger_index: int) -> None:
        if isinstance(trigger_index, bool) or not isinstance(trigger_index, int | np.integer) or trigger_index < 0:
            raise ValueError(f"camera {self.camera}: trigger index must be an integer >= 0, got {trigger_index!r}")

    def _check_meta(self, meta: FrameMeta, pixel_format: str, status: str, image: np.ndarray) -> None:
        if meta.camera != self.camera:
            raise ValueError(f"frame of camera {meta.camera!r} given to the writer of camera {self.camera!r}")
        self._check_trigger(meta.trigger_index)
        if pixel_format not in PIXEL_FORMAT_CODES:
            raise ValueError(f"camera {self.camera}: unknown pixel format {pixel_format!r}, expected one of {sorted(PIXEL_FORMAT_CODES)}")
        if status not in STATUS_CODES:
            raise ValueError(f"camera {self.camera}: unknown frame status {status!r}, expected one of {sorted(STATUS_CODES)}")
        shape = expected_shape(pixel_format, meta.width, meta.height)
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.shape != shape:
            got = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
            raise ValueError(f"camera {self.camera}: a {meta.width}x{meta.height} {pixel_format} frame must be a {shape} uint8 array, got {got}")

    def _commit(self, trigger: int, kind: EntryKind, host_ns: int, fields: tuple | None,
                payload: memoryview | bytes, checksum: int) -> Commit:
        with self._lock:
            if self._state is not WriterState.OPEN:
                raise WriterClosed(self._last_error or f"camera {self.camera}: the writer is closed")
            slot = trigger % self.files.index_entries
            self._check_slot(trigger, slot)
            seq = self._next_seq
            offset = length = 0
            live = self._live
            if fields is not None:
                block = self.files.block
                length = block + round_up(len(payload), block)
                offset = self._allocate(length)
                # Publish the overwrite frontier before writing: a reader then knows that
                # records within one ring length behind it may be torn by this write.
                _U8.pack_into(live, _LIVE_HEAD, offset + length)
                pack_frame_header(self._header_block, fields, seq)
                self._write_record(payload, length, self.files.physical(offset))
            pack_entry(self._index, slot * ENTRY_BYTES, seq, trigger, int(kind), offset, length, host_ns, checksum)
            self._next_seq = seq + 1
            if fields is not None:
                self._head = offset + length
                self._frames += 1
            else:
                self._gaps += 1
            self._newest = trigger if self._newest is None else max(self._newest, trigger)
            _U8.pack_into(live, _LIVE_HEAD, self._head)
            _I8.pack_into(live, _LIVE_NEWEST, self._newest)
            _U8.pack_into(live, _LIVE_NEXT_SEQ, seq + 1)  # last: readers take next_seq as the newest commit
            return Commit(self.camera, seq, trigger, kind, offset, length, time.monotonic_ns())

    def _write_record(self, payload: memoryview | bytes, length: int, position: int) -> None:
        """Header block (packed already), payload, zero padding: one pwritev without copying
        the payload where O_DIRECT allows (page-aligned pixels whose size is a block multiple,
        as :func:`page_aligned_empty` gives), else through the aligned staging buffer."""
        block = self.files.block
        n = len(payload)
        aligned = n % block == 0 and np.frombuffer(payload, np.uint8).ctypes.data % BLOCK == 0
        if not self.direct_io or aligned:
            parts = [memoryview(self._header_block)[:block], payload]
            if length - block - n:
                parts.append(memoryview(self._zeros)[: length - block - n])
            written = os.pwritev(self._fd, parts, position)
        else:
            self._ensure_buffer(length)
            buffer = self._buffer
            buffer[:block] = self._header_block[:block]
            buffer[block : block + n] = payload
            buffer[block + n : length] = self._zeros[: length - block - n]
            written = os.pwrite(self._fd, memoryview(buffer)[:length], position)
        if written != length:
            raise OSError(errno.EIO, f"{self.files.data_path}: short write ({written} of {length} bytes)")

    def _check_slot(self, trigger: int, slot: int) -> None:
        old = read_entry(self._index, slot * ENTRY_BYTES)
        if old is None:
            return
        old_seq, held = old
        if held == trigger:
            raise ValueError(f"camera {self.camera}: trigger index {trigger} is already written (seq {old_seq})")
        if held > trigger:
            raise ValueError(
                f"camera {self.camera}: trigger index {trigger} is older than the index keeps "
                f"({self.files.index_entries} entries; its slot holds trigger index {held})"
            )
        if self.config.mode is StorageMode.RECORD and old_seq >= self._archive_mark(force=True).seq:
            self._stop_full(f"its index ({self.files.index_entries} entries) holds trigger index {held}, not yet archived")

    def _archive_mark(self, *, force: bool = False):
        now = time.monotonic()
        if force or now - self._mark_checked > 1.0:
            self._mark = read_archive_mark(self.files.folder)
            self._mark_checked = now
        return self._mark

    def _allocate(self, length: int) -> int:
        capacity = self.files.capacity_bytes
        if length > capacity:
            raise ValueError(f"camera {self.camera}: a record of {length} bytes is larger than the ring ({capacity} bytes)")
        offset = self._head
        if offset % capacity + length > capacity:
            offset = round_up(offset, capacity)  # records never straddle the end: next lap
        if self.config.mode is StorageMode.RECORD:
            fill = (offset + length - self._archive_mark().end) / capacity
            if fill > self.config.warn_fill or fill > 1:
                fill = (offset + length - self._archive_mark(force=True).end) / capacity
            if fill > 1:
                self._stop_full(f"{capacity} bytes of ring hold frames not yet archived")
            if fill >= self.config.warn_fill and not self._warned:
                self._warned = True
                log.warning("camera %s: ring %s is %.0f %% full of unarchived frames (record mode stops at 100 %%; "
                            "run oms archive)", self.camera, self.files.data_path, 100 * fill)
            elif fill < self.config.warn_fill:
                self._warned = False
        return offset

    def _stop_full(self, why: str) -> None:
        volume = mount_point(self.files.folder)
        free = os.statvfs(volume)
        free_bytes = free.f_bavail * free.f_frsize
        self._state = WriterState.STOPPED_FULL
        self._last_error = (
            f"camera {self.camera}: ring {self.files.data_path} on volume {volume} is full in record mode "
            f"({why}; {free_bytes} bytes ({free_bytes / 1e9:.2f} GB) free on the volume); "
            f"recording of this camera stopped: archive the session (oms archive) to free ring space"
        )
        log.error("%s", self._last_error)
        raise RecordingFull(errno.ENOSPC, self._last_error)

    # --- syncing, status, closing ----------------------------------------------------
    def _sync_point(self) -> tuple[int, int, int]:
        with self._lock:
            return self._next_seq, self._fd, self.files.index_fd

    def _sync_failed(self, exc: OSError) -> None:  # reported in status
        self._last_error = f"camera {self.camera}: sync failed: {exc}"
        log.error("%s", self._last_error)

    def sync(self) -> int:
        """fdatasync data and index; returns the seq below which every record is durable."""
        return self._syncer.sync()

    def wait_durable(self, seq: int, timeout_s: float) -> bool:
        """Block until record ``seq`` is synced (True) or the timeout passes (False)."""
        return self._syncer.wait_durable(seq, timeout_s)

    def status(self) -> WriterStatus:
        with self._lock:
            capacity = self.files.capacity_bytes
            used = self._head - (self._mark.end if self.config.mode is StorageMode.RECORD else max(self._head - capacity, 0))
            return WriterStatus(
                self.camera, self._state, self.config.mode, self.config.encoding, self.direct_io,
                self._frames, self._gaps, self._next_seq, self._syncer.synced_seq, min(used / capacity, 1.0),
                capacity, self._newest, self._last_error,
            )

    def close(self) -> None:
        """Final sync, then release the files; idempotent."""
        if self._state is WriterState.CLOSED:
            return
        self._syncer.stop()
        try:
            self.sync()
        finally:
            with self._lock:
                self._state = WriterState.CLOSED
                os.close(self._fd)
                self._fd = -1
                self._index.release()  # the views pin the index map: release them before it closes
                self._live.release()
                self.files.close()
                for buffer in (self._buffer, self._header_block, self._zeros):
                    buffer.close()

    def __enter__(self) -> CameraWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class SessionWriter:
    """The writers of every camera of one session folder, and its manifest."""

    folder: pathlib.Path
    session_id: uuid.UUID
    writers: dict[str, CameraWriter] = field(default_factory=dict)

    @classmethod
    def create(cls, folder: pathlib.Path, cameras: Sequence[CameraSpec | str], config: RingConfig, *,
               session_id: uuid.UUID | None = None, manifest: dict[str, Any] | None = None) -> SessionWriter:
        """Make the session folder, preallocate every camera's ring, write the manifest.
        Raises VolumeFull (naming the volume and its free space) before any frame is taken."""
        folder = pathlib.Path(folder)
        specs = [CameraSpec(c) if isinstance(c, str) else c for c in cameras]
        names = [s.name for s in specs]
        if not specs or len(set(names)) != len(names):
            raise ValueError(f"a session needs one or more cameras with distinct names, got {names}")
        if folder.exists() and any(folder.iterdir()):
            raise FileExistsError(f"{folder}: not empty (a new session needs a new folder)")
        session_id = session_id or uuid.uuid4()
        folder.mkdir(parents=True, exist_ok=True)
        session = cls(folder, session_id)
        try:
            entries = []
            for spec in specs:
                camera_config = replace(
                    config,
                    ring_bytes=spec.ring_bytes or config.ring_bytes,
                    index_entries=spec.index_entries or config.index_entries,
                )
                session.writers[spec.name] = CameraWriter.create(folder, spec.name, session_id, camera_config)
                entries.append({"name": spec.name, "ring_bytes": camera_config.ring_bytes,
                                "index_entries": camera_config.index_entries, "block": camera_config.block})
            write_json_atomically(folder / "manifest.json", new_manifest(
                session_id, entries, mode=config.mode.value, encoding=config.encoding.value,
                jpeg_quality=config.jpeg_quality, sync_interval_s=config.sync_interval_s, **(manifest or {})))
        except BaseException:
            session.close()
            raise
        return session

    @classmethod
    def open(cls, folder: pathlib.Path, config: RingConfig) -> SessionWriter:
        """Reopen a session after a stop or crash (recovery runs per camera)."""
        manifest = read_manifest(folder)
        session = cls(pathlib.Path(folder), manifest.session_id)
        try:
            for name in manifest.cameras:
                session.writers[name] = CameraWriter.open(folder, name, config)
        except BaseException:
            session.close()
            raise
        return session

    def camera(self, name: str) -> CameraWriter:
        try:
            return self.writers[name]
        except KeyError:
            raise ValueError(f"session {self.folder} has no camera {name!r} (it has {sorted(self.writers)})") from None

    def write_frame(self, meta: FrameMeta, image: np.ndarray) -> Commit:
        return self.camera(meta.camera).write_frame(meta, image)

    def write_gap(self, camera: str, trigger_index: int, kind: GapKind, host_receive_ns: int) -> Commit:
        return self.camera(camera).write_gap(trigger_index, kind, host_receive_ns)

    def status(self) -> dict[str, WriterStatus]:
        return {name: writer.status() for name, writer in self.writers.items()}

    def close(self) -> None:
        errors = []
        for writer in self.writers.values():
            try:
                writer.close()
            except OSError as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "CameraSpec",
    "CameraWriter",
    "Commit",
    "FrameMeta",
    "GapKind",
    "RecordingFull",
    "RingConfig",
    "SessionWriter",
    "VolumeFull",
    "WriterClosed",
    "WriterState",
    "WriterStatus",
    "expected_shape",
    "page_aligned_empty",
    "stored_stride",
]
