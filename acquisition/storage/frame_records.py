"""A frame record's stored layout: the shape and stride of its payload, the header the
writer stores before it and its index entry (``docs/storage.md`` "Record", "Entry"), and
page-aligned frame buffers."""

from __future__ import annotations

import enum
import mmap
import struct
from typing import TYPE_CHECKING, Any

import numpy as np

from acquisition.rig_model import Encoding
from acquisition.storage.format import (
    ENTRY_BYTES,
    ENTRY_DTYPE,
    FORMAT_VERSION,
    NONE_I64,
    PIXEL_FORMAT_CODES,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    STATUS_CODES,
    EncodingCode,
    fold_one,
)

if TYPE_CHECKING:
    from acquisition.storage.writer_types import FrameMeta

ENCODING_CODES = {
    Encoding.RAW: EncodingCode.RAW,
    Encoding.JPEG: EncodingCode.JPEG,
    Encoding.LOSSLESS: EncodingCode.ZSTD_ROWDELTA,
}
CHANNELS = {"Mono8": 1, "BayerRG8": 1, "RGB8": 3}


def enum_value(x: Any) -> str:
    """An enum's value, or the value itself (metadata may carry either)."""
    return x.value if isinstance(x, enum.Enum) else x


def as_i64(x: int | None) -> int:
    """An optional integer as stored: ``None`` is ``NONE_I64``."""
    return NONE_I64 if x is None else int(x)


def expected_shape(pixel_format: str, width: int, height: int) -> tuple[int, ...]:
    if pixel_format in ("Mono12p", "BayerRG12p"):
        return (width * height * 3 // 2,)
    channels = CHANNELS[pixel_format]
    return (height, width) if channels == 1 else (height, width, channels)


def page_aligned_empty(shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialised uint8 array on page-aligned memory: copy a camera's frame into one
    and the O_DIRECT writer stores it without another copy."""
    size = int(np.prod(shape))
    return np.frombuffer(mmap.mmap(-1, max(size, 1)), np.uint8, size).reshape(shape)


def stored_stride(pixel_format: str, width: int) -> int:
    if pixel_format in ("Mono12p", "BayerRG12p"):
        return width * 3 // 2
    return width * CHANNELS[pixel_format]


_STRUCT_CODES = {"u1": "B", "u2": "H", "u4": "I", "u8": "Q", "i1": "b", "i2": "h", "i4": "i", "i8": "q"}


def struct_of(dtype: np.dtype) -> struct.Struct:
    """The little-endian ``struct`` layout of a packed structured dtype, field for field."""
    parts = []
    for name in dtype.names:
        field = dtype.fields[name][0]
        parts.append(f"{field.itemsize}s" if field.kind == "S" else _STRUCT_CODES[f"{field.kind}{field.itemsize}"])
    layout = struct.Struct("<" + "".join(parts))
    if layout.size != dtype.itemsize:
        raise ValueError(f"dtype {dtype} is not packed: {dtype.itemsize} bytes, its fields {layout.size}")
    return layout


# The record header and the index entry as the writer packs them, derived from the dtypes
# of format.py: struct packing into the writer's preallocated header block and straight
# into the mmapped index costs a few µs a frame, where a NumPy structured row to build,
# seal and copy cost ~10x that.
RECORD_HEADER_STRUCT = struct_of(RECORD_HEADER_DTYPE)
ENTRY_STRUCT = struct_of(ENTRY_DTYPE)
_HEADER_WORDS = struct.Struct(f"<{RECORD_HEADER_BYTES // 8 - 1}Q")  # the words the check covers
_ENTRY_WORDS = struct.Struct(f"<{ENTRY_BYTES // 8}Q")
_CHECK = struct.Struct("<Q")
_U64 = (1 << 64) - 1
assert RECORD_HEADER_STRUCT.size == RECORD_HEADER_BYTES and ENTRY_STRUCT.size == ENTRY_BYTES


def frame_header_fields(meta: FrameMeta, pixel_format: str, status: str, encoding: EncodingCode, rows: int,
                        payload_bytes: int, payload_xxh3: int, session_bytes: bytes, name: bytes) -> tuple:
    """A frame record header's fields after its seq (the seq is set at commit, the check last)."""
    return (
        int(meta.trigger_index), as_i64(meta.device_frame_id), as_i64(meta.device_timestamp_ns),
        int(meta.host_receive_ns), meta.width, meta.height,
        stored_stride(pixel_format, meta.width),  # the payload's rows are contiguous
        PIXEL_FORMAT_CODES[pixel_format], int(encoding), STATUS_CODES[status], rows, payload_bytes,
        payload_xxh3, session_bytes, name, b"",
    )


def pack_frame_header(block: mmap.mmap | memoryview | bytearray, fields: tuple, seq: int) -> None:
    """Write the sealed 160-byte record header (``fields`` from :func:`frame_header_fields`)
    at the start of ``block``; the rest of ``block`` is left as it is (zeros)."""
    RECORD_HEADER_STRUCT.pack_into(block, 0, RECORD_MAGIC, FORMAT_VERSION, RECORD_HEADER_BYTES, seq, *fields, 0)
    _CHECK.pack_into(block, RECORD_HEADER_BYTES - 8, fold_one(_HEADER_WORDS.unpack_from(block, 0)))


def pack_entry(index: memoryview, position: int, seq: int, trigger_index: int, kind: int, offset: int,
               length: int, host_receive_ns: int, payload_xxh3: int) -> None:
    """Write one sealed 64-byte index entry at byte ``position`` of ``index``."""
    check = fold_one((seq, trigger_index & _U64, kind, offset, length, host_receive_ns & _U64, payload_xxh3))
    ENTRY_STRUCT.pack_into(index, position, seq, trigger_index, kind, offset, length, host_receive_ns,
                           payload_xxh3, check)


def read_entry(index: memoryview, position: int) -> tuple[int, int] | None:
    """(seq, trigger_index) of the entry at byte ``position``, or None when it is empty or torn."""
    words = _ENTRY_WORDS.unpack_from(index, position)
    if words[0] == 0 or words[-1] != fold_one(words[:-1]):
        return None
    trigger = words[1] - (1 << 64) if words[1] >> 63 else words[1]
    return words[0], trigger
