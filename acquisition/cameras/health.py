"""Frame accounting for ``Camera.health()``: delivered, lost by frame-id gaps, incomplete.

Shared by every backend, so the daemon reads the same numbers whatever the transport.
Losses are counted from the unwrapped device frame ids of each acquisition (a stop and
start is not a gap). A frame that arrives late (Aravis completes one after newer ones)
fills the gap it had opened; a duplicate delivery is neither lost nor counted twice as
a gap filler. Memory is bounded: late arrivals are recognised within the last
``RECENT_IDS`` ids.

A frame id that jumps further ahead than the camera could have counted in the time since
the newest frame (at most ``MAX_FRAME_RATE_HZ``, plus ``ALWAYS_PLAUSIBLE_GAP``) is not
believed on its own: one stale or garbled id (seen from a fake GigE camera restarted under
load, 65,400 "lost" frames out of one incomplete buffer) must not count as a loss. If the
next frame follows it, the counter really jumped (a device reset) and accounting
re-anchors there, again without counting the jump as lost frames.
"""

from __future__ import annotations

from collections import deque

from acquisition.cameras.frame_ids import FrameIdUnwrapper
from acquisition.cameras.protocol import FrameStatus

RECENT_IDS = 4096
MAX_FRAME_RATE_HZ = 10_000.0  # above any machine-vision camera this appliance drives
ALWAYS_PLAUSIBLE_GAP = 64  # frames: a burst of loss needs no elapsed time to be believed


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
        self._suspect: int | None = None  # an implausibly far id, believed once the next follows it

    def record(self, frame_id: int, status: FrameStatus, host_receive_ns: int) -> None:
        self.delivered += 1
        if status is not FrameStatus.COMPLETE:
            self.incomplete += 1
        self.last_frame_id = frame_id
        previous_ns, self.last_frame_host_ns = self.last_frame_host_ns, host_receive_ns
        value = self._unwrapper.peek(frame_id)  # taken as seen below, unless not believed
        if self._newest is not None and value - self._newest - 1 > self._plausible_gap(previous_ns, host_receive_ns):
            if self._suspect != value - 1:  # one implausible id: not believed yet
                self._suspect = value
            else:
                self._reanchor(frame_id)  # the next frame follows it: the counter jumped
            return
        self._unwrapper.unwrap(frame_id)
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

    @staticmethod
    def _plausible_gap(previous_ns: int | None, now_ns: int) -> float:
        elapsed_s = 0.0 if previous_ns is None else max(now_ns - previous_ns, 0) / 1e9
        return ALWAYS_PLAUSIBLE_GAP + elapsed_s * MAX_FRAME_RATE_HZ

    def _reanchor(self, frame_id: int) -> None:
        self.start_acquisition()
        self._first = self._newest = self._unwrapper.unwrap(frame_id)
        self._remember(self._newest)

    def _remember(self, value: int) -> None:
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(value)
        self._recent_set.add(value)
