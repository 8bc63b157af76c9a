"""The live tap's shared-memory layout (one file in /dev/shm per camera).

    header (4096 bytes): magic "OMSTAP01", version, n_slots, slot_bytes, published
    n_slots x [ slot header (128 bytes) | pixels (slot_bytes) ]

Trigger index ``k`` goes to slot ``k % n_slots``. Each slot is a seqlock: its ``seq``
is odd while the writer fills it and even once it is whole; a reader that sees the same
even ``seq`` before and after reading has a whole frame. ``number`` counts every frame
the writer published (1, 2, ...): a reader that skips numbers fell behind. Ordering of
the plain stores relies on x86-64's total store order (the local servers' CPUs).
"""

from __future__ import annotations

import numpy as np

TAP_MAGIC = b"OMSTAP01"
TAP_VERSION = 1
HEADER_BYTES = 4096
SLOT_HEADER_BYTES = 128
DEFAULT_DIRECTORY = "/dev/shm"

TAP_HEADER_DTYPE = np.dtype(
    [
        ("magic", "S8"),
        ("version", "<u4"),
        ("n_slots", "<u4"),
        ("slot_bytes", "<u8"),
        ("published", "<u8"),  # frames published so far (the newest one's number)
        ("writer_pid", "<u8"),
        ("camera", "S32"),
    ]
)

SLOT_DTYPE = np.dtype(
    [
        ("seq", "<u8"),  # seqlock: odd while being written
        ("number", "<u8"),  # publication number of the frame in the slot
        ("trigger_index", "<i8"),
        ("width", "<u4"),
        ("height", "<u4"),
        ("stride", "<u4"),
        ("pixel_format", "S12"),
        ("nbytes", "<u8"),
        ("device_frame_id", "<i8"),
        ("device_timestamp_ns", "<i8"),
        ("host_receive_ns", "<i8"),
        ("published_ns", "<i8"),  # time.monotonic_ns() when the slot became whole
    ]
)
assert SLOT_DTYPE.itemsize <= SLOT_HEADER_BYTES

NONE_I64 = np.iinfo(np.int64).min


def tap_name(prefix: str, camera: str) -> str:
    """The shared-memory file name of ``camera``'s tap under a host's ``prefix``."""
    for label, value in (("prefix", prefix), ("camera", camera)):
        if not value or "/" in value or "\x00" in value:
            raise ValueError(f"live tap {label} must be a non-empty name without '/', got {value!r}")
    return f"oms-tap-{prefix}-{camera}"


def slot_stride(slot_bytes: int) -> int:
    return SLOT_HEADER_BYTES + -(-slot_bytes // 64) * 64
