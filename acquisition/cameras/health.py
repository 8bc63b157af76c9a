"""Frame accounting for ``Camera.health()``: delivered, lost by frame-id gaps, incomplete.

Shared by every backend, so the daemon reads the same numbers whatever the transport.
Losses are counted from the unwrapped device frame ids of each acquisition (a stop and
start is not a gap). A frame that arrives late (Aravis completes one after newer ones)
fills the gap it had opened; a duplicate delivery is neither lost nor counted twice as
a gap filler. Memory is bounded: late arrivals are recognised within the last
``RECENT_IDS`` ids.
"""

from __future__ import annotations

from collections import deque

from acquisition.cameras.frame_ids import FrameIdUnwrapper
from acquisition.cameras.protocol import FrameStatus

RECENT_IDS = 4096


class FrameAccounting:
    def __init__(self) -> None:
        self.delivered = 0
        self.lost = 0
        self.incomplete = 0
        self.last_frame_id: int | None = None
        self.last_frame_host_ns: int | None = None
        self.start_acquisition()

    def start_acquisition(self) -> None:
        """A new acquisition: frame ids are compared afresh (no gap across a restart)."""
        self._unwrapper = FrameIdUnwrapper()
        self._first: int | None = None
        self._newest: int | None = None
        self._recent: deque[int] = deque(maxlen=RECENT_IDS)
        self._recent_set: set[int] = set()

    def record(self, frame_id: int, status: FrameStatus, host_receive_ns: int) -> None:
        self.delivered += 1
        if status is not FrameStatus.COMPLETE:
            self.incomplete += 1
        self.last_frame_id = frame_id
        self.last_frame_host_ns = host_receive_ns
        value = self._unwrapper.unwrap(frame_id)
        if self._newest is None or self._first is None:
            self._first = self._newest = value
        elif value > self._newest:
            self.lost += value - self._newest - 1
            self._newest = value
        elif value in self._recent_set:
            return  # a duplicate delivery
        elif value > self._first and self.lost > 0:
            self.lost -= 1  # late: it had been counted in a gap
        self._remember(value)

    def _remember(self, value: int) -> None:
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(value)
        self._recent_set.add(value)
