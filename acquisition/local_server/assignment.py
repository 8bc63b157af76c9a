"""What :class:`~acquisition.local_server.trigger_index.TriggerIndexAssigner` decides for
each delivered frame (:class:`Assignment`) and its counters (:class:`AssignerSnapshot`)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from acquisition.local_server.sync_records import Gap, SyncAlarm


class Decision(enum.Enum):
    FILED = "filed"  # file it under ``index``
    DUPLICATE = "duplicate"  # the same frame was already filed under ``index``: drop it
    LATE = "late"  # ``index`` is right but was already closed as a gap: keep it apart
    UNASSIGNABLE = "unassignable"  # no trustworthy index (``reason`` says why)


class Basis(enum.Enum):
    ANCHOR = "anchor"  # host receive time against the pulse timeline
    TIMESTAMP = "timestamp"  # device timestamp on the clock fit
    FRAME_ID = "frame_id"  # unwrapped device frame id


NO_GAPS: tuple[Gap, ...] = ()
NO_ALARMS: tuple[SyncAlarm, ...] = ()


@dataclass(frozen=True, slots=True)
class Assignment:
    """The decision for one delivered frame, and what it closed.

    ``residual`` is the timestamp's offset from the fitted pulse grid in periods;
    ``lag_ns`` host receive time less the pulse's edge; ``exposure_ns`` the exposure on
    the host clock, corrected through the camera's clock fit (timestamp basis only).
    ``gaps`` and ``alarms`` are those this frame made final. ``refiled`` is non-empty only
    when this frame showed that the segment's anchor frame had arrived late (more than
    half a period): the frames filed since the anchor (all still inside the reorder
    window) move from the old to the new index, and an ``anchor_shift`` alarm says so.
    """

    decision: Decision
    index: int | None
    frame_id: int
    unwrapped_id: int | None
    basis: Basis | None
    residual: float | None
    lag_ns: int | None
    exposure_ns: int | None
    reason: str = ""
    gaps: tuple[Gap, ...] = NO_GAPS
    alarms: tuple[SyncAlarm, ...] = NO_ALARMS
    refiled: tuple[tuple[int, int], ...] = ()  # (old index, new index) of earlier frames to move


@dataclass(frozen=True)
class AssignerSnapshot:
    camera: str
    anchored: bool
    basis: Basis | None
    newest_index: int | None
    filed: int
    duplicates: int
    late: int
    unassignable: int
    pulses_missed: int
    frames_lost: int
    gaps: dict[str, int]  # gap records per GapKind value
    reanchors: int
    drift_ppm: float | None
    lag_ns: float | None
