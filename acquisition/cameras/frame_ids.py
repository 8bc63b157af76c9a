"""Device frame ids: how many frames were lost between two consecutive deliveries.

GigE Vision block ids are 16-bit and skip 0: after 65535 comes 1. GenTL producers and
GigE Vision 2.0 extended ids count on (64-bit) and never wrap in practice. A counter
that restarted (the device was reset) is not a loss; it is reported as such.
"""

from __future__ import annotations

GIGE_BLOCK_ID_MAX = 0xFFFF  # 16-bit block id; 0 is reserved, so the cycle is 1..65535


def frames_lost_between(previous_id: int, current_id: int) -> int:
    """Frames missing between two consecutively delivered frame ids (0 when gap-free).

    Both ids within 1..65535 are treated as 16-bit GigE block ids: 65535 → 1 is
    gap-free, 65534 → 2 lost one frame each side of the wrap (65535 and 1).
    Raises ValueError for a repeated id or one that went backwards without a wrap.
    """
    if previous_id < 0 or current_id < 0:
        raise ValueError(
            f"frame ids must be >= 0, got previous {previous_id} and current {current_id}"
        )
    if current_id > previous_id:
        return current_id - previous_id - 1
    if 1 <= current_id < previous_id <= GIGE_BLOCK_ID_MAX and previous_id - current_id > GIGE_BLOCK_ID_MAX // 2:
        # wrapped: previous+1 .. 65535, then 1 .. current-1 are missing
        return (GIGE_BLOCK_ID_MAX - previous_id) + (current_id - 1)
    raise ValueError(
        f"frame id went from {previous_id} to {current_id}: not increasing and not a 16-bit wrap"
    )


class FrameIdUnwrapper:
    """Maps device frame ids onto one increasing count, across 16-bit GigE wraps.

    Frames may arrive out of order (Aravis delivers a frame completed late by packet
    resends or its retention timeout after newer ones): each id is placed at the
    candidate nearest the newest id seen, so a late frame lands just behind it.
    """

    def __init__(self) -> None:
        self._newest: int | None = None
        self._newest_raw = -1  # the device id behind the newest value

    def peek(self, frame_id: int) -> int:
        """The value :meth:`unwrap` would give ``frame_id``, without taking it as seen."""
        newest = self._newest
        if newest is not None and frame_id == self._newest_raw + 1 and (
            frame_id <= GIGE_BLOCK_ID_MAX or newest == self._newest_raw
        ):  # the common case, one frame after the newest: no candidates to weigh
            return newest + 1
        if frame_id < 0:
            raise ValueError(f"frame ids must be >= 0, got {frame_id}")
        if newest is None or frame_id == 0 or frame_id > GIGE_BLOCK_ID_MAX:
            return frame_id  # first id, or a counter that does not wrap at 16 bits
        # id n of cycle c is c * 65535 + n; take the cycle nearest the newest id
        cycle = max(newest - 1, 0) // GIGE_BLOCK_ID_MAX
        candidates = [(cycle + k) * GIGE_BLOCK_ID_MAX + frame_id for k in (-1, 0, 1) if cycle + k >= 0]
        return min(candidates, key=lambda c: abs(c - newest))

    def unwrap(self, frame_id: int) -> int:
        value = self.peek(frame_id)
        if self._newest is None or value > self._newest:
            self._newest, self._newest_raw = value, frame_id
        return value


def count_lost(frame_ids: list[int]) -> int:
    """Frames never delivered among ``frame_ids`` (in delivery order, wraps and late
    arrivals allowed): the span of the unwrapped ids less the distinct ids seen."""
    if not frame_ids:
        return 0
    unwrapper = FrameIdUnwrapper()
    unwrapped = {unwrapper.unwrap(i) for i in frame_ids}
    return max(unwrapped) - min(unwrapped) + 1 - len(unwrapped)
