"""The on-disk format of a camera's ring: file headers, record headers, index entries.

Everything is little-endian and described by NumPy structured dtypes, so that
``numpy_reader.py`` (NumPy and the standard library only) and this package read the
same bytes the same way. ``docs/storage.md`` is the written spec; a test checks that
the constants here match it.

Two files per camera:
- ``frames.omsr``: a 4096-byte file header, then the data area. A frame record starts
  on a 4096-byte boundary: a 160-byte record header, the payload, zero padding to the
  next boundary (so that O_DIRECT writes stay aligned).
- ``index.omsi``: a 4096-byte file header (its second half holds the writer's live
  counters), then one 64-byte entry per slot; trigger index ``k`` lives in slot
  ``k % capacity``: O(1) lookup.
"""

from __future__ import annotations

import enum

import numpy as np

FORMAT_VERSION = 1
BLOCK = 4096  # alignment of every record and of both file headers
DATA_MAGIC = b"OMSRING\x00"
INDEX_MAGIC = b"OMSINDEX"
RECORD_MAGIC = 0x46534D4F  # b"OMSF" read as a little-endian u32
NAME_BYTES = 32  # camera names are stored as at most 32 UTF-8 bytes
NONE_I64 = np.iinfo(np.int64).min  # "no value" for device frame id / timestamp
LIVE_OFFSET = 2048  # where the index header's live counters start
_HASH_SEED = np.uint64(0x9E3779B97F4A7C15)
_HASH_PRIME = np.uint64(0xFF51AFD7ED558CCD)


class Layout(enum.IntEnum):
    RING = 0  # fixed data area, wraps: a recording volume
    LINEAR = 1  # grows, never wraps: an archive copy


class EntryKind(enum.IntEnum):
    EMPTY = 0
    FRAME = 1
    MISSED_PULSE = 2  # no exposure for this trigger index at this camera
    TRANSPORT_LOSS = 3  # the camera exposed, the frame never reached the host intact


class EncodingCode(enum.IntEnum):
    RAW = 0
    JPEG = 1
    ZSTD_ROWDELTA = 2  # the "lossless" encoding: row differences mod 256, then zstd level 1


PIXEL_FORMAT_CODES = {"Mono8": 1, "BayerRG8": 2, "RGB8": 3, "Mono12p": 4, "BayerRG12p": 5}
STATUS_CODES = {"complete": 0, "incomplete": 1, "corrupt": 2}

DATA_HEADER_DTYPE = np.dtype(
    [
        ("magic", "S8"),
        ("version", "<u4"),
        ("header_bytes", "<u4"),
        ("layout", "<u4"),
        ("block", "<u4"),
        ("capacity_bytes", "<u8"),  # size of the data area (ring); 0 for a linear file
        ("session_id", "S16"),
        ("camera", f"S{NAME_BYTES}"),
        ("created_ns", "<i8"),
        ("check", "<u8"),
    ]
)

INDEX_HEADER_DTYPE = np.dtype(
    [
        ("magic", "S8"),
        ("version", "<u4"),
        ("header_bytes", "<u4"),
        ("layout", "<u4"),
        ("entry_bytes", "<u4"),
        ("capacity_entries", "<u8"),
        ("session_id", "S16"),
        ("camera", f"S{NAME_BYTES}"),
        ("data_capacity_bytes", "<u8"),
        ("check", "<u8"),
    ]
)

# The writer's live counters, at LIVE_OFFSET of the index header. Hints for readers
# (newest record, fill level); recovery trusts none of them except synced_seq, which
# only ever lags the truth (it is stored after each sync has completed).
LIVE_DTYPE = np.dtype(
    [
        ("next_seq", "<u8"),  # one more than the newest committed record's seq
        ("head", "<u8"),  # overwrite frontier: logical end of the record being or last written
        ("synced_seq", "<u8"),  # every record with seq < this had been synced to the device
        ("writer_pid", "<u8"),
        ("newest_trigger", "<i8"),
    ]
)

RECORD_HEADER_DTYPE = np.dtype(
    [
        ("magic", "<u4"),
        ("version", "<u2"),
        ("header_bytes", "<u2"),
        ("seq", "<u8"),
        ("trigger_index", "<i8"),
        ("device_frame_id", "<i8"),
        ("device_timestamp_ns", "<i8"),
        ("host_receive_ns", "<i8"),
        ("width", "<u4"),
        ("height", "<u4"),
        ("stride", "<u4"),
        ("pixel_format", "u1"),
        ("encoding", "u1"),
        ("status", "u1"),
        ("filter_rows", "u1"),  # ZSTD_ROWDELTA: row distance of the difference filter
        ("payload_bytes", "<u8"),
        ("payload_xxh3", "<u8"),
        ("session_id", "S16"),
        ("camera", f"S{NAME_BYTES}"),
        ("reserved", "S24"),
        ("check", "<u8"),
    ]
)

ENTRY_DTYPE = np.dtype(
    [
        ("seq", "<u8"),  # 1, 2, 3, ... in commit order; 0: empty slot
        ("trigger_index", "<i8"),
        ("kind", "<u8"),  # EntryKind
        ("offset", "<u8"),  # logical offset of the frame record (FRAME only)
        ("length", "<u8"),  # bytes the record occupies, padding included (FRAME only)
        ("host_receive_ns", "<i8"),
        ("payload_xxh3", "<u8"),  # repeats the record header's, so archive can compare
        ("check", "<u8"),
    ]
)

RECORD_HEADER_BYTES = RECORD_HEADER_DTYPE.itemsize
ENTRY_BYTES = ENTRY_DTYPE.itemsize
assert RECORD_HEADER_BYTES == 160 and ENTRY_BYTES == 64  # the spec's sizes
assert DATA_HEADER_DTYPE.itemsize <= BLOCK and INDEX_HEADER_DTYPE.itemsize <= LIVE_OFFSET


class StorageFormatError(ValueError):
    """A file that is not, or no longer, what the format says; the message names it."""


class UnknownCamera(ValueError):
    """A camera name the session folder does not hold; the message lists the ones it has."""


def fold_check(words: np.ndarray) -> np.ndarray:
    """The structure check of headers and entries: (N, W) uint64 words -> (N,) uint64.

    h = seed; for each word: h = (h xor w) * prime; h ^= h >> 29 (all mod 2^64).
    Not a cryptographic hash: it catches torn and garbled headers and entries, and it is
    computed vectorised over a whole index (recovery) with NumPy alone.
    """
    h = np.full(words.shape[0], _HASH_SEED, dtype=np.uint64)
    shift = np.uint64(29)
    for column in range(words.shape[1]):
        h ^= words[:, column]
        h *= _HASH_PRIME
        h ^= h >> shift
    return h


def fold_one(words: tuple[int, ...] | list[int]) -> int:
    """fold_check of one row in plain integers (unsigned 64-bit words): ~10x faster than
    NumPy for a single row, so the writer seals each record and entry with it."""
    h = int(_HASH_SEED)
    prime = int(_HASH_PRIME)
    for w in words:
        h = ((h ^ w) * prime) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 29
    return h


def checked(array: np.ndarray) -> np.ndarray:
    """The ``check`` each row of a structured array (last field ``check``) should carry."""
    raw = np.ascontiguousarray(array).view(np.uint64).reshape(array.shape[0], -1)
    if raw.shape[0] == 1:  # the writer's and reader's per-record path
        return np.array([fold_one(raw[0, :-1].tolist())], dtype=np.uint64)
    return fold_check(raw[:, :-1])


def seal(array: np.ndarray) -> np.ndarray:
    """Set the ``check`` field of every row in place; returns the array."""
    array["check"] = checked(array)
    return array


def encode_name(name: str) -> bytes:
    raw = name.encode("utf-8")
    if not name or len(raw) > NAME_BYTES or "\x00" in name:
        raise ValueError(
            f"camera name must be 1..{NAME_BYTES} UTF-8 bytes without NUL, got {name!r}"
        )
    return raw


def round_up(n: int, block: int = BLOCK) -> int:
    return -(-n // block) * block
