"""The live tap's writer: the newest raw frames of one camera in shared memory.

``publish`` costs one copy of the pixels into the slot of the frame's trigger index;
it never waits on a reader (there is nothing to wait on: readers only read).
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pathlib
import time

import numpy as np

from acquisition.livetap.layout import (
    DEFAULT_DIRECTORY,
    HEADER_BYTES,
    NONE_I64,
    SLOT_DTYPE,
    TAP_HEADER_DTYPE,
    TAP_MAGIC,
    TAP_VERSION,
    slot_stride,
    tap_name,
)


class LiveTapWriter:
    """One camera's tap: ``n_slots`` frames of up to ``slot_bytes`` each (1.31 MB for 1280x1024 Mono8)."""

    def __init__(self, prefix: str, camera: str, *, slot_bytes: int, n_slots: int = 8,
                 directory: str | os.PathLike = DEFAULT_DIRECTORY) -> None:
        if not isinstance(n_slots, int) or n_slots < 2:
            raise ValueError(f"live tap n_slots must be an integer >= 2, got {n_slots!r}")
        if not isinstance(slot_bytes, int) or slot_bytes < 1:
            raise ValueError(f"live tap slot_bytes must be a positive integer, got {slot_bytes!r}")
        self.camera = camera
        self.path = pathlib.Path(directory) / tap_name(prefix, camera)
        self.n_slots = n_slots
        self.slot_bytes = slot_bytes
        self._stride = slot_stride(slot_bytes)
        size = HEADER_BYTES + n_slots * self._stride
        temporary = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        fd = os.open(temporary, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self._memory = np.frombuffer(self._map, np.uint8)
        self._header = np.frombuffer(self._map, TAP_HEADER_DTYPE, 1, 0)
        self._header[0] = (TAP_MAGIC, TAP_VERSION, n_slots, slot_bytes, 0, os.getpid(), camera.encode()[:32])
        self._slots = [np.frombuffer(self._map, SLOT_DTYPE, 1, HEADER_BYTES + i * self._stride) for i in range(n_slots)]
        os.replace(temporary, self.path)  # readers see a whole tap or none (a restarted writer replaces it)
        self._published = 0

    def publish(self, trigger_index: int, image: np.ndarray, *, pixel_format: str, width: int, height: int,
                stride: int, device_frame_id: int | None = None, device_timestamp_ns: int | None = None,
                host_receive_ns: int = 0) -> int:
        """Copy one frame into the tap; returns its publication number."""
        if self._map is None:
            raise RuntimeError(f"live tap {self.path} is closed")
        if isinstance(trigger_index, bool) or not isinstance(trigger_index, int | np.integer) or trigger_index < 0:
            raise ValueError(f"live tap {self.path}: trigger index must be an integer >= 0, got {trigger_index!r}")
        if image.dtype != np.uint8 or image.size > self.slot_bytes:
            raise ValueError(f"live tap {self.path}: frame of {image.size} {image.dtype} values does not fit a {self.slot_bytes}-byte uint8 slot")
        index = trigger_index % self.n_slots
        slot = self._slots[index]
        seq = int(slot["seq"][0])
        slot["seq"] = seq + 1  # odd: being written
        start = HEADER_BYTES + index * self._stride + 128
        # one copy, straight from the frame's strides (no contiguous temporary of a strided frame)
        np.copyto(self._memory[start : start + image.size].reshape(image.shape), image)
        number = self._published + 1
        slot[0] = (seq + 1, number, trigger_index, width, height, stride, pixel_format.encode()[:12], image.size,
                   NONE_I64 if device_frame_id is None else device_frame_id,
                   NONE_I64 if device_timestamp_ns is None else device_timestamp_ns,
                   host_receive_ns, time.monotonic_ns())
        slot["seq"] = seq + 2  # even: whole
        self._published = number
        self._header["published"] = number
        return number

    def close(self, *, unlink: bool = True) -> None:
        if self._map is None:
            return
        self._slots = []
        self._header = None
        self._memory = None
        with contextlib.suppress(BufferError):  # a caller still holds a view: unmapped at exit
            self._map.close()
        self._map = None
        if unlink:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> LiveTapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
