"""The live tap's reader: frames of a trigger index from several cameras, zero-copy.

A :class:`TapFrame`'s ``pixels`` is a read-only view into shared memory. The writer
may reuse its slot at any time (it never waits), so after using the view call
``frame.valid()``: True means the pixels were not touched meanwhile. ``copy=True``
returns checked private pixels instead.
"""

from __future__ import annotations

import contextlib
import enum
import mmap
import os
import pathlib
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from acquisition.livetap.layout import (
    DEFAULT_DIRECTORY,
    HEADER_BYTES,
    NONE_I64,
    SLOT_DTYPE,
    SLOT_HEADER_BYTES,
    TAP_HEADER_DTYPE,
    TAP_MAGIC,
    TAP_VERSION,
    slot_stride,
    tap_name,
)


class TapState(enum.Enum):
    READY = "ready"
    PENDING = "pending"  # not arrived yet (or being written right now)
    FELL_BEHIND = "fell_behind"  # the slot already holds a newer trigger index


@dataclass(frozen=True)
class TapFrame:
    camera: str
    trigger_index: int
    number: int  # publication number (1, 2, ...): gaps between two reads = frames missed
    width: int
    height: int
    stride: int
    pixel_format: str
    device_frame_id: int | None
    device_timestamp_ns: int | None
    host_receive_ns: int
    published_ns: int  # monotonic clock at publication
    pixels: np.ndarray  # read-only view (or a copy with copy=True)
    _slot: np.ndarray
    _seq: int

    def valid(self) -> bool:
        """True while the writer has not begun to reuse this frame's slot."""
        return int(self._slot["seq"][0]) == self._seq


class _Tap:
    def __init__(self, path: pathlib.Path, camera: str) -> None:
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no live tap of camera {camera!r} (is its local server running?)") from None
        try:
            size = os.fstat(fd).st_size
            if size < HEADER_BYTES:
                raise ValueError(f"{path}: not a live tap (only {size} bytes)")
            self.map = mmap.mmap(fd, size, access=mmap.ACCESS_READ)
        finally:
            os.close(fd)
        header = np.frombuffer(self.map, TAP_HEADER_DTYPE, 1, 0)
        if header["magic"][0] != TAP_MAGIC or int(header["version"][0]) != TAP_VERSION:
            raise ValueError(f"{path}: not a live tap of version {TAP_VERSION}")
        self.header = header
        self.n_slots = int(header["n_slots"][0])
        stride = slot_stride(int(header["slot_bytes"][0]))
        self.slots = [np.frombuffer(self.map, SLOT_DTYPE, 1, HEADER_BYTES + i * stride) for i in range(self.n_slots)]
        self.data_offsets = [HEADER_BYTES + i * stride + SLOT_HEADER_BYTES for i in range(self.n_slots)]
        self.memory = np.frombuffer(self.map, np.uint8)


def _shape(pixel_format: str, width: int, height: int, nbytes: int) -> tuple[int, ...]:
    if pixel_format == "RGB8":
        return (height, width, 3)
    if pixel_format in ("Mono8", "BayerRG8"):
        return (height, width)
    return (nbytes,)


class LiveTapReader:
    """Attach to the taps of ``cameras`` under ``prefix``; only reads shared memory."""

    def __init__(self, prefix: str, cameras: Sequence[str], *, directory: str | os.PathLike = DEFAULT_DIRECTORY) -> None:
        self.cameras = list(cameras)
        self._taps = {c: _Tap(pathlib.Path(directory) / tap_name(prefix, c), c) for c in self.cameras}

    def published(self, camera: str) -> int:
        """How many frames the camera's writer has published (the newest number)."""
        return int(self._tap(camera).header["published"][0])

    def _tap(self, camera: str) -> _Tap:
        try:
            return self._taps[camera]
        except KeyError:
            raise ValueError(f"live tap reader has no camera {camera!r} (it reads {', '.join(self.cameras)})") from None

    def try_fetch(self, camera: str, trigger_index: int, *, copy: bool = False) -> tuple[TapState, TapFrame | None]:
        """The frame of ``trigger_index`` if it is whole now; never blocks."""
        tap = self._tap(camera)
        index = trigger_index % tap.n_slots
        slot = tap.slots[index]
        seq = int(slot["seq"][0])
        if seq % 2:
            return TapState.PENDING, None
        meta = slot[0].copy()
        if int(slot["seq"][0]) != seq:
            return TapState.PENDING, None
        held = int(meta["trigger_index"])
        if seq == 0 or held < trigger_index:
            return TapState.PENDING, None
        if held > trigger_index:
            return TapState.FELL_BEHIND, None
        nbytes = int(meta["nbytes"])
        pixel_format = bytes(meta["pixel_format"]).decode()
        start = tap.data_offsets[index]
        pixels = tap.memory[start : start + nbytes].reshape(
            _shape(pixel_format, int(meta["width"]), int(meta["height"]), nbytes))
        if copy:
            pixels = pixels.copy()
            if int(slot["seq"][0]) != seq:
                return TapState.FELL_BEHIND, None
        frame = TapFrame(
            camera, held, int(meta["number"]), int(meta["width"]), int(meta["height"]), int(meta["stride"]),
            pixel_format,
            None if int(meta["device_frame_id"]) == NONE_I64 else int(meta["device_frame_id"]),
            None if int(meta["device_timestamp_ns"]) == NONE_I64 else int(meta["device_timestamp_ns"]),
            int(meta["host_receive_ns"]), int(meta["published_ns"]), pixels, slot, seq,
        )
        return TapState.READY, frame

    def gather(self, trigger_index: int, cameras: Sequence[str] | None = None, *, timeout_s: float,
               copy: bool = False, poll_s: float = 0.0002) -> dict[str, TapFrame]:
        """Frames of ``trigger_index`` from ``cameras`` (all by default): what arrived
        before the timeout; a camera whose slot moved past it is left out at once."""
        waiting = list(self.cameras if cameras is None else cameras)
        for camera in waiting:
            self._tap(camera)
        found: dict[str, TapFrame] = {}
        deadline = time.monotonic() + timeout_s
        while waiting:
            for camera in list(waiting):
                state, frame = self.try_fetch(camera, trigger_index, copy=copy)
                if state is TapState.READY:
                    found[camera] = frame
                if state is not TapState.PENDING:
                    waiting.remove(camera)
            if not waiting or time.monotonic() >= deadline:
                break
            time.sleep(poll_s)
        return found

    def newest(self, camera: str, *, copy: bool = False) -> TapFrame | None:
        """The newest whole frame of ``camera``, or None before the first."""
        tap = self._tap(camera)
        best = max(range(tap.n_slots), key=lambda i: int(tap.slots[i]["number"][0]))
        if int(tap.slots[best]["number"][0]) == 0:
            return None
        state, frame = self.try_fetch(camera, int(tap.slots[best]["trigger_index"][0]), copy=copy)
        return frame if state is TapState.READY else None

    def close(self) -> None:
        for tap in self._taps.values():
            tap.slots = []
            tap.header = tap.memory = None
            with contextlib.suppress(BufferError):  # a caller still holds a zero-copy view: unmapped at exit
                tap.map.close()
        self._taps = {}

    def __enter__(self) -> LiveTapReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
