"""A camera's two files (``frames.omsr`` and ``index.omsi``): create, open, check, read.

Shared by the writer, the reader, recovery, verify and archive. Readers map the index
read-only and ``pread`` the data file: nothing they do takes a lock the writer waits on.
"""

from __future__ import annotations

import contextlib
import errno
import mmap
import os
import pathlib
import shutil
import time
import uuid
from dataclasses import dataclass

import numpy as np

from acquisition.storage.format import (
    BLOCK,
    DATA_HEADER_DTYPE,
    DATA_MAGIC,
    ENTRY_BYTES,
    ENTRY_DTYPE,
    FORMAT_VERSION,
    INDEX_HEADER_DTYPE,
    INDEX_MAGIC,
    LIVE_DTYPE,
    LIVE_OFFSET,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    Layout,
    StorageFormatError,
    checked,
    encode_name,
    seal,
)
from acquisition.storage.session_folder import DATA_FILE, INDEX_FILE


class VolumeFull(OSError):
    """The volume cannot hold what was asked; the message names the volume and its free space."""


def mount_point(path: pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(os.path.abspath(path))
    while not os.path.ismount(path):
        path = path.parent
    return path


def volume_full_message(path: pathlib.Path, wanted: int) -> str:
    volume = mount_point(path.parent if not path.is_dir() else path)
    free = shutil.disk_usage(volume).free
    return (
        f"{path}: volume {volume} is full: {wanted} bytes wanted, {free} bytes "
        f"({free / 1e9:.2f} GB) free"
    )


def _preallocate(fd: int, size: int, path: pathlib.Path) -> None:
    try:
        os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise VolumeFull(errno.ENOSPC, volume_full_message(path, size)) from None
        if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
            raise
        os.ftruncate(fd, size)  # a file system without fallocate: sparse, checked by writes


def _header_bytes(header: np.ndarray) -> bytes:
    return seal(header).tobytes().ljust(BLOCK, b"\x00")


def create_files(
    folder: pathlib.Path,
    camera: str,
    session_id: uuid.UUID,
    *,
    capacity_bytes: int,
    index_entries: int,
    block: int = BLOCK,
    layout: Layout = Layout.RING,
) -> None:
    """Create and preallocate both files of one camera; refuses to replace existing ones."""
    if block < 256 or block & (block - 1) or block > BLOCK:
        raise ValueError(f"block must be a power of two within 256..{BLOCK}, got {block!r}")
    if layout is Layout.RING and (capacity_bytes <= 0 or capacity_bytes % block):
        raise ValueError(f"capacity_bytes must be a positive multiple of {block}, got {capacity_bytes!r}")
    if not isinstance(index_entries, int) or index_entries < 1:
        raise ValueError(f"index_entries must be a positive integer, got {index_entries!r}")
    folder.mkdir(parents=True, exist_ok=True)
    name = encode_name(camera)
    data = np.zeros(1, DATA_HEADER_DTYPE)
    data[0] = (DATA_MAGIC, FORMAT_VERSION, BLOCK, int(layout), block,
               capacity_bytes if layout is Layout.RING else 0, session_id.bytes, name, time.time_ns(), 0)
    index = np.zeros(1, INDEX_HEADER_DTYPE)
    index[0] = (INDEX_MAGIC, FORMAT_VERSION, BLOCK, int(layout), ENTRY_BYTES, index_entries,
                session_id.bytes, name, capacity_bytes if layout is Layout.RING else 0, 0)
    for path, header, size in (
        (folder / DATA_FILE, data, BLOCK + (capacity_bytes if layout is Layout.RING else 0)),
        (folder / INDEX_FILE, index, BLOCK + index_entries * ENTRY_BYTES),
    ):
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            if layout is Layout.RING:
                _preallocate(fd, size, path)
            else:
                os.ftruncate(fd, size)
            os.pwrite(fd, _header_bytes(header), 0)
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise
        os.close(fd)


def _check_header(raw: bytes, dtype: np.dtype, magic: bytes, path: pathlib.Path) -> np.void:
    if len(raw) < BLOCK:
        raise StorageFormatError(f"{path}: truncated ({len(raw)} bytes; expected a {BLOCK}-byte header)")
    header = np.frombuffer(raw[: dtype.itemsize], dtype)
    if header["magic"][0] != magic.rstrip(b"\x00"):  # NumPy strips a bytes field's trailing NULs
        raise StorageFormatError(f"{path}: not an OMS file (expected magic {magic!r})")
    version = int(header["version"][0])
    if version > FORMAT_VERSION:
        raise StorageFormatError(
            f"{path}: format version {version} is newer than this reader (it reads 1..{FORMAT_VERSION})"
        )
    if header["check"][0] != checked(header)[0]:
        raise StorageFormatError(f"{path}: header is corrupt (its check does not match)")
    return header[0]


@dataclass(frozen=True)
class RecordRead:
    header: np.void | None  # None when the bytes at the offset are no record header
    payload: bytes | None


class RingFiles:
    """One camera's open file pair. ``writable`` maps the index read-write (the writer only)."""

    def __init__(self, folder: pathlib.Path, *, writable: bool = False) -> None:
        self.folder = pathlib.Path(folder)
        self.data_path = self.folder / DATA_FILE
        self.index_path = self.folder / INDEX_FILE
        for path in (self.data_path, self.index_path):
            if not path.is_file():
                raise StorageFormatError(f"{path}: missing (expected the camera's ring and index files)")
        self.data_fd = os.open(self.data_path, os.O_RDWR if writable else os.O_RDONLY)
        try:
            self._open(writable)
        except BaseException:
            self.close()
            raise

    def _open(self, writable: bool) -> None:
        data = _check_header(os.pread(self.data_fd, BLOCK, 0), DATA_HEADER_DTYPE, DATA_MAGIC, self.data_path)
        self.layout = Layout(int(data["layout"]))
        self.block = int(data["block"])
        self.capacity_bytes = int(data["capacity_bytes"])
        self.session_id = uuid.UUID(bytes=bytes(data["session_id"]).ljust(16, b"\x00"))
        self.camera = bytes(data["camera"]).decode("utf-8")
        size = os.fstat(self.data_fd).st_size
        if self.layout is Layout.RING and size < BLOCK + self.capacity_bytes:
            raise StorageFormatError(
                f"{self.data_path}: truncated ({size} bytes; the header says {BLOCK + self.capacity_bytes})"
            )
        self._index_file = open(self.index_path, "r+b" if writable else "rb")  # noqa: SIM115
        index = _check_header(self._index_file.read(BLOCK), INDEX_HEADER_DTYPE, INDEX_MAGIC, self.index_path)
        self.index_entries = int(index["capacity_entries"])
        if bytes(index["session_id"]).ljust(16, b"\x00") != self.session_id.bytes or bytes(index["camera"]) != bytes(data["camera"]):
            raise StorageFormatError(f"{self.index_path}: belongs to another session or camera than {self.data_path}")
        expected = BLOCK + self.index_entries * ENTRY_BYTES
        size = os.fstat(self._index_file.fileno()).st_size
        if size < expected:
            raise StorageFormatError(f"{self.index_path}: truncated ({size} bytes; the header says {expected})")
        access = mmap.ACCESS_WRITE if writable else mmap.ACCESS_READ
        self._map = mmap.mmap(self._index_file.fileno(), expected, access=access)
        self.live = np.frombuffer(self._map, LIVE_DTYPE, 1, LIVE_OFFSET)
        self.entries = np.frombuffer(self._map, ENTRY_DTYPE, self.index_entries, BLOCK)

    @property
    def index_fd(self) -> int:
        return self._index_file.fileno()

    def physical(self, offset: int) -> int:
        """File position of logical data offset ``offset``."""
        if self.layout is Layout.RING:
            return BLOCK + offset % self.capacity_bytes
        return BLOCK + offset

    def read_record(self, offset: int, length: int, *, payload: bool = True) -> RecordRead:
        """The record header (checked) and payload at logical ``offset``; no checksum check."""
        want = length if payload else min(length, RECORD_HEADER_BYTES)
        raw = os.pread(self.data_fd, want, self.physical(offset))
        if len(raw) < RECORD_HEADER_BYTES:
            return RecordRead(None, None)
        header = np.frombuffer(raw[:RECORD_HEADER_BYTES], RECORD_HEADER_DTYPE)
        if header["magic"][0] != RECORD_MAGIC or header["check"][0] != checked(header)[0]:
            return RecordRead(None, None)
        if not payload:
            return RecordRead(header[0], None)
        end = self.block + int(header["payload_bytes"][0])  # the payload starts one block in
        if end > len(raw):
            return RecordRead(header[0], None)
        return RecordRead(header[0], raw[self.block : end])

    def close(self) -> None:
        if getattr(self, "entries", None) is not None:
            self.entries = None
            self.live = None
        if getattr(self, "_map", None) is not None:
            with contextlib.suppress(BufferError):  # a caller still holds a view; the OS unmaps at exit
                self._map.close()
            self._map = None
        if getattr(self, "_index_file", None) is not None:
            self._index_file.close()
            self._index_file = None
        if self.data_fd >= 0:
            os.close(self.data_fd)
            self.data_fd = -1
