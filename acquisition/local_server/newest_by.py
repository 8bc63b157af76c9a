"""The newest trigger index a camera had filed by each host receive time: what the
trigger box's authoritative pulse count is checked against."""

from __future__ import annotations

import bisect


class NewestBy:
    """The newest filed index by each receive time, for the pulse-count check; bounded
    (a count report is checked against frames of the last few seconds only)."""

    KEEP = 256

    def __init__(self) -> None:
        self._times: list[int] = []
        self._newest: list[int] = []

    def note(self, recv: int, index: int) -> None:
        times, newest = self._times, self._newest
        if times and recv < times[-1]:
            recv = times[-1]  # delivery order is the order that counts
        top = max(index, newest[-1]) if newest else index
        times.append(recv)
        newest.append(top)
        if len(times) > 2 * self.KEEP:
            del times[: self.KEEP], newest[: self.KEEP]

    def shift_since(self, since_ns: int, shift: int) -> None:
        """The indices noted at or after ``since_ns`` were ``shift`` off (an anchor moved)."""
        start = bisect.bisect_left(self._times, since_ns)
        newest = self._newest
        for i in range(start, len(newest)):
            newest[i] += shift
        for i in range(max(start, 1), len(newest)):  # keep it a running maximum
            newest[i] = max(newest[i], newest[i - 1])

    def get(self, at_ns: int) -> int | None:
        i = bisect.bisect_right(self._times, at_ns)
        return self._newest[i - 1] if i else None
