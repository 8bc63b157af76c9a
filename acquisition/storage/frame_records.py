"""A frame record's stored layout: the shape and stride of its payload, the header row the
writer stores before it (``docs/storage.md`` "Record"), and page-aligned frame buffers."""

from __future__ import annotations

import enum
import mmap
from typing import TYPE_CHECKING, Any

import numpy as np

from acquisition.rig_model import Encoding
from acquisition.storage.checksum import payload_checksum
from acquisition.storage.format import (
    FORMAT_VERSION,
    NONE_I64,
    PIXEL_FORMAT_CODES,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    STATUS_CODES,
    EncodingCode,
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


def frame_header(meta: FrameMeta, pixel_format: str, status: str, encoding: EncodingCode, rows: int,
                 payload: memoryview | bytes, session_bytes: bytes, name: bytes) -> np.ndarray:
    """The header row of one frame record, before its seq is set and it is sealed."""
    header = np.zeros(1, RECORD_HEADER_DTYPE)
    stride = stored_stride(pixel_format, meta.width)  # the payload's rows are contiguous
    header[0] = (
        RECORD_MAGIC, FORMAT_VERSION, RECORD_HEADER_BYTES, 0, int(meta.trigger_index),
        as_i64(meta.device_frame_id), as_i64(meta.device_timestamp_ns), int(meta.host_receive_ns),
        meta.width, meta.height, stride, PIXEL_FORMAT_CODES[pixel_format], int(encoding),
        STATUS_CODES[status], rows, len(payload), payload_checksum(payload), session_bytes,
        name, b"", 0,
    )
    return header
