"""Trigger-index assignment: which pulse opened the shutter of each delivered frame.

DESIGN.md "The unit that ties everything together is the trigger index". Per camera:

- **Anchor.** The first frame (and the first after :meth:`TriggerIndexAssigner.reanchor`,
  e.g. on a reconnect) goes to the pulse whose edge is nearest its host receive time
  less the expected receive latency (within half a period; never a pulse whose edge is
  after the frame arrived).
- **Timestamp basis.** Later frames are placed by their device timestamp on the
  camera's clock fit (:class:`~acquisition.local_server.clock_fit.DeviceClockFit`:
  offset + drift, robust, online): index = anchor + round(Δts / period). This ignores
  delivery order, so a frame Aravis completes late, after newer ones, lands where it
  belongs. A timestamp off the pulse grid (more than ``max_residual`` of a period) or a
  pulse that is implausible for the receive time is unassignable; ``reanchor_after`` of
  those in a row mean the device clock jumped: the camera is re-anchored.
- **Frame-id basis** (no device timestamp, e.g. viky): index = base + unwrapped frame
  id (16-bit GigE wrap to 1 handled). A missed pulse does not advance a frame counter, so
  the receive times are watched: ``confirm_frames`` frames in a row arriving one period
  (or more) later than usual, all by the same amount, shift the base: the pulse was
  missed. The frames filed one index low before the shift was confirmed are still
  inside the reorder window and are refiled (``Assignment.refiled``), so no frame stays
  under a wrong index as long as ``confirm_frames <= reorder_window``.
- **Gaps.** A run of indices with no frame is final once the newest filed index is
  ``reorder_window`` past it (a late frame inside the window still fills it). The frame
  ids either side tell a missed pulse (counter did not advance) from a transport loss
  (counter skipped); a disconnect and the unbounded ends are their own kinds.
- **Pulse count.** Where a counting trigger box reports its count, the count is
  authoritative: :meth:`check_pulse_count` raises an alarm when this camera has filed a
  frame under an index the box had not yet emitted.

Pure logic: no clocks read, no sleeping, no I/O. Memory is bounded (``memory`` final
indices remembered for duplicate detection, ``reorder_window`` pending, a bounded fit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from acquisition.cameras.frame_ids import FrameIdUnwrapper
from acquisition.local_server.assignment import (
    NO_ALARMS,
    NO_GAPS,
    AssignerSnapshot,
    Assignment,
    Basis,
    Decision,
)
from acquisition.local_server.clock_fit import DeviceClockFit
from acquisition.local_server.newest_by import NewestBy
from acquisition.local_server.pulse_timeline import PulseTimeline
from acquisition.local_server.sync_records import AlarmKind, Gap, GapKind, SyncAlarm


@dataclass(slots=True)
class _Filed:
    uid: int
    ts: int | None


@dataclass
class _Counts:
    filed: int = 0
    duplicates: int = 0
    late: int = 0
    unassignable: int = 0
    pulses_missed: int = 0
    frames_lost: int = 0
    reanchors: int = 0
    gaps: dict[str, int] = field(default_factory=lambda: {k.value: 0 for k in GapKind})


class TriggerIndexAssigner:
    """Assigns trigger indices to one camera's frames, in delivery order.

    ``receive_latency_ns``: expected delay from a pulse's edge to the host receiving the
    frame (exposure, readout, transfer); only the anchor uses it. ``max_delivery_ns``:
    the oldest a frame may be on arrival and still be placed by its timestamp (a host
    holds ``n_buffers`` frames at most: older means the device clock jumped).
    Not thread-safe: one assigner per camera, called from that camera's grab thread.
    """

    def __init__(
        self,
        camera: str,
        timeline: PulseTimeline,
        *,
        receive_latency_ns: int = 0,
        reorder_window: int = 8,
        max_residual: float = 0.25,
        reanchor_after: int = 8,
        confirm_frames: int = 3,
        max_delivery_ns: int = 10_000_000_000,
        memory: int = 4096,
    ) -> None:
        if not isinstance(camera, str) or not camera:
            raise ValueError(f"camera must be a non-empty string, got {camera!r}")
        checks = (
            ("receive_latency_ns", receive_latency_ns, 0),
            ("reorder_window", reorder_window, 1),
            ("reanchor_after", reanchor_after, 1),
            ("confirm_frames", confirm_frames, 1),
            ("max_delivery_ns", max_delivery_ns, 1),
            ("memory", memory, 16),
        )
        for name, value, least in checks:
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"assigner {name} must be an integer >= {least}, got {value!r}")
        if not 0 < max_residual < 0.5:
            raise ValueError(
                f"assigner max_residual must be within (0, 0.5) periods, got {max_residual!r}"
            )
        self.camera = camera
        self.timeline = timeline
        self.receive_latency_ns = receive_latency_ns
        self.reorder_window = reorder_window
        self.max_residual = max_residual
        self.reanchor_after = reanchor_after
        self.confirm_frames = confirm_frames
        self.max_delivery_ns = max_delivery_ns
        self.memory = memory
        self._fit = DeviceClockFit(timeline.period_ns)
        self._counts = _Counts()
        self._finished = False
        self._segment_floor = 0  # lowest index the current segment may still file
        self._segment_kind = GapKind.UNDELIVERED  # what a hole before its first frame is
        # (index, uid) of the last final frame before it
        self._segment_before: tuple[int, int] | None = None
        self._recent: dict[int, int] = {}  # final filed index -> uid (the newest ``memory``)
        self._newest_by = NewestBy()  # the pulse-count check spans segments
        self._start_segment()

    # -- public verbs ------------------------------------------------------------------

    def assign(
        self, frame_id: int, device_timestamp_ns: int | None, host_receive_ns: int
    ) -> Assignment:
        """Decide one delivered frame (call in delivery order)."""
        if self._finished:
            raise RuntimeError(f"camera {self.camera!r}: assigner already finished")
        if not isinstance(frame_id, int) or frame_id < 0:
            raise ValueError(
                f"camera {self.camera!r}: frame id must be an integer >= 0, got {frame_id!r}"
            )
        if device_timestamp_ns is not None and device_timestamp_ns < 0:
            raise ValueError(
                f"camera {self.camera!r}: device timestamp must be >= 0 ns or None, got {device_timestamp_ns!r}"
            )
        uid = self._unwrap.unwrap(frame_id)
        gaps: list[Gap] = []
        alarms: list[SyncAlarm] = []
        if not self._anchored:
            return self._anchor(frame_id, uid, device_timestamp_ns, host_receive_ns, gaps, alarms)
        if device_timestamp_ns is not None and self._has_ts:
            located = self._by_timestamp(
                frame_id, uid, device_timestamp_ns, host_receive_ns, gaps, alarms
            )
            if isinstance(located, Assignment):
                return located
            index, residual = located
            basis = Basis.TIMESTAMP
        else:
            index, residual = self._by_frame_id(uid, host_receive_ns, alarms), None
            basis = Basis.FRAME_ID
        result = self._place(frame_id, uid, device_timestamp_ns, host_receive_ns, index, residual,
                             basis, gaps, alarms)  # fmt: skip
        if self._refiled:  # this frame moved the young segment: say so, whatever its own fate
            result = dataclasses.replace(result, refiled=self._refiled)
            self._refiled = ()
        return result

    def reanchor(self) -> tuple[Gap, ...]:
        """The camera was reopened (or its clock restarted): close what is pending; the
        next frame anchors afresh, and the indices in between become a ``disconnected`` gap."""
        gaps: list[Gap] = []
        alarms: list[SyncAlarm] = []
        self._flush(gaps, alarms)
        self._close_segment(GapKind.DISCONNECTED)
        self._counts.reanchors += 1
        return tuple(gaps)

    def check_pulse_count(self, count: int, at_ns: int) -> tuple[SyncAlarm, ...]:
        """The trigger box had emitted ``count`` pulses at host time ``at_ns``
        (authoritative): an alarm if a frame received by then was filed at or past it."""
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"pulse count must be an integer >= 0, got {count!r}")
        newest = self._newest_by.get(at_ns)
        if newest is None or newest < count:
            return NO_ALARMS
        return (
            SyncAlarm(
                AlarmKind.PULSE_COUNT, self.camera, newest, float(newest + 1 - count), 0.0,
                f"camera {self.camera!r} filed a frame under trigger index {newest}, but the trigger "
                f"box had counted only {count} pulses when it arrived ({newest + 1 - count} ahead)",
            ),
        )  # fmt: skip

    def finish(self, pulses_emitted: int) -> tuple[Gap, ...]:
        """The session's pulses are over (``pulses_emitted`` in all): close every run,
        including the indices after this camera's last frame."""
        if not isinstance(pulses_emitted, int) or pulses_emitted < 0:
            raise ValueError(f"pulses_emitted must be an integer >= 0, got {pulses_emitted!r}")
        gaps: list[Gap] = []
        alarms: list[SyncAlarm] = []
        self._flush(gaps, alarms)
        last = self._last_final
        if last is not None and last[0] + 1 <= pulses_emitted - 1:
            gaps.append(self._gap(GapKind.UNDELIVERED, last[0] + 1, pulses_emitted - 1, 0, 0,
                                  before=(last[0], last[1])))  # fmt: skip
        elif last is None and self._segment_floor <= pulses_emitted - 1:
            gaps.append(self._gap(self._segment_kind, self._segment_floor, pulses_emitted - 1, 0, 0,
                                  before=self._segment_before))  # fmt: skip
        self._finished = True
        return tuple(gaps)

    def snapshot(self) -> AssignerSnapshot:
        c = self._counts
        return AssignerSnapshot(
            camera=self.camera,
            anchored=self._anchored,
            basis=self._basis,
            newest_index=self._newest,
            filed=c.filed,
            duplicates=c.duplicates,
            late=c.late,
            unassignable=c.unassignable,
            pulses_missed=c.pulses_missed,
            frames_lost=c.frames_lost,
            gaps=dict(c.gaps),
            reanchors=c.reanchors,
            drift_ppm=self._fit.drift_ppm if self._has_ts and self._anchored else None,
            lag_ns=self._lag_base,
        )

    @property
    def clock_fit(self) -> DeviceClockFit:
        return self._fit

    @property
    def _basis(self) -> Basis | None:
        """How the current segment places its frames (None until it is anchored)."""
        if not self._anchored:
            return None
        return Basis.TIMESTAMP if self._has_ts else Basis.FRAME_ID

    # -- segments ------------------------------------------------------------------------

    def _start_segment(self) -> None:
        self._anchored = False
        self._has_ts = False
        self._unwrap = FrameIdUnwrapper()
        self._pending: dict[int, _Filed] = {}
        self._last_final: tuple[int, int, int | None] | None = None  # (index, uid, ts)
        self._newest: int | None = None
        self._id_base = 0
        self._off_grid_run = 0
        self._segment_filed = 0
        self._segment_started_ns = 0
        self._refiled: tuple[tuple[int, int], ...] = ()
        self._late_run: list[tuple[int, int, int]] = []  # (excess lag, uid, recv) of late frames
        self._lag_base: float | None = None

    def _close_segment(self, kind: GapKind) -> None:
        last = self._last_final
        if last is not None:
            self._segment_floor = last[0] + 1
            self._segment_before = (last[0], last[1])
        self._segment_kind = kind
        self._start_segment()

    # -- the three ways to an index ----------------------------------------------------------

    def _anchor(
        self,
        frame_id: int,
        uid: int,
        ts: int | None,
        recv: int,
        gaps: list[Gap],
        alarms: list[SyncAlarm],
    ) -> Assignment:
        timeline = self.timeline
        index = timeline.index_near(recv - self.receive_latency_ns)
        if timeline.edge_ns(index) > recv:
            index -= 1  # a frame never arrives before the pulse that exposed it
        if index < self._segment_floor:
            why = (
                f"received {timeline.first_edge_ns - recv} ns before the first pulse"
                if index < 0
                else f"anchors to trigger index {index}, already closed (the segment starts at {self._segment_floor})"
            )
            return self._unassignable(frame_id, uid, Basis.ANCHOR, why, alarms, index=None)
        self._anchored = True
        self._segment_started_ns = recv
        self._has_ts = ts is not None
        if ts is not None:
            self._fit.anchor(index, ts)
        self._id_base = index - uid
        self._lag_base = float(recv - timeline.edge_ns(index))
        residual = 0.0 if ts is not None else None
        return self._place(frame_id, uid, ts, recv, index, residual, Basis.ANCHOR, gaps, alarms)

    def _by_timestamp(
        self, frame_id: int, uid: int, ts: int, recv: int, gaps: list[Gap], alarms: list[SyncAlarm]
    ) -> tuple[int, float] | Assignment:
        index, residual = self._fit.locate(ts)
        edge = self.timeline.edge_ns(index)
        why = ""
        if abs(residual) > self.max_residual:
            why = f"device timestamp {ts} ns is {residual:+.3f} periods off the pulse grid"
            kind = AlarmKind.OFF_GRID
        elif edge > recv + self.timeline.period_ns / 2:
            shift = self._anchor_shift(index, recv, alarms)
            if shift:
                return index + shift, residual
            why = f"timestamp places it at trigger index {index}, after its receive time {recv} ns"
            kind = AlarmKind.OFF_GRID
        elif edge < recv - self.max_delivery_ns:
            why = f"timestamp places it at trigger index {index}, implausibly old for its receive time {recv} ns"
            kind = AlarmKind.OFF_GRID
        if not why:
            self._off_grid_run = 0
            return index, residual
        self._off_grid_run += 1
        alarms.append(SyncAlarm(kind, self.camera, index, abs(residual), self.max_residual,
                                f"camera {self.camera!r}: {why}"))  # fmt: skip
        if self._off_grid_run < self.reanchor_after:
            return self._unassignable(frame_id, uid, Basis.TIMESTAMP, why, alarms, index=None)
        # The device clock jumped: re-anchor on this frame's receive time.
        alarms.append(SyncAlarm(
            AlarmKind.CLOCK_JUMP, self.camera, None, float(self._off_grid_run), float(self.reanchor_after),
            f"camera {self.camera!r}: {self._off_grid_run} frames in a row off its clock fit; re-anchored",
        ))  # fmt: skip
        self._flush(gaps, alarms)
        self._close_segment(GapKind.UNDELIVERED)
        self._counts.reanchors += 1
        uid = self._unwrap.unwrap(frame_id)
        return self._anchor(frame_id, uid, ts, recv, gaps, alarms)

    def _by_frame_id(self, uid: int, recv: int, alarms: list[SyncAlarm]) -> int:
        index = self._id_base + uid
        period = self.timeline.period_ns
        base = self._lag_base
        if base is None:
            return index
        excess = recv - self.timeline.edge_ns(index) - base
        if excess < -period / 2:
            shift = self._anchor_shift(index, recv, alarms)
            if shift:
                return index + shift
            # Arrived before its pulse could have been: the counter ran ahead of the pulses.
            shift = round(excess / period)
            self._id_base += shift
            alarms.append(SyncAlarm(
                AlarmKind.COUNTER_AHEAD, self.camera, index + shift, float(-shift), 0.0,
                f"camera {self.camera!r}: frame id {uid} arrived {-excess / 1e6:.1f} ms early for "
                f"trigger index {index}; its counter ran {-shift} ahead of the pulses",
            ))  # fmt: skip
            self._late_run.clear()
            return index + shift
        if excess > period / 2:
            run = self._late_run
            run.append((int(excess), uid, recv))
            lates = [r[0] for r in run]
            if len(run) >= self.confirm_frames and max(lates) - min(lates) < period / 2:
                shift = round(sorted(lates)[len(lates) // 2] / period)
                self._id_base += shift
                moved = self._refile_since(run[0][1], run[0][2], shift)
                first = index + shift - len(moved)
                run.clear()
                alarms.append(SyncAlarm(
                    AlarmKind.MISSED_PULSE_INFERRED, self.camera, first, float(shift), 0.0,
                    f"camera {self.camera!r} (no device timestamps): frames arrive {shift} period(s) "
                    f"late by their frame ids: {shift} pulse(s) missed before trigger index {first}"
                    + (f"; {len(moved)} frame(s) refiled" if moved else ""),
                ))  # fmt: skip
                return index + shift
            if len(run) >= self.confirm_frames:
                del run[0]
        else:
            self._late_run.clear()
        return index

    def _refile_since(
        self, first_uid: int, first_recv: int, shift: int
    ) -> tuple[tuple[int, int], ...]:
        """Move the pending frames from frame id ``first_uid`` on up by ``shift`` (a missed
        pulse seen late, without timestamps); those already final stay where they are."""
        moving = sorted((k for k, v in self._pending.items() if v.uid >= first_uid), reverse=True)
        for k in moving:
            self._pending[k + shift] = self._pending.pop(k)
        if not moving:
            return ()
        self._refiled = tuple((k, k + shift) for k in moving)
        self._newest = max(self._pending)
        self._newest_by.shift_since(first_recv, shift)
        return self._refiled

    def _anchor_shift(self, index: int, recv: int, alarms: list[SyncAlarm]) -> int:
        """A frame arrived before the pulse its index names. In a young segment (nothing
        final yet) that means the anchor frame itself came late: move the segment back
        (returns the shift, < 0; 0 where it does not apply)."""
        if self._last_final is not None or self._segment_filed > self.reorder_window:
            return 0
        timeline = self.timeline
        target = timeline.index_near(recv - self.receive_latency_ns)
        if timeline.edge_ns(target) > recv:
            target -= 1
        shift = target - index
        lowest = min(self._pending, default=index)
        if shift >= 0 or lowest + shift < self._segment_floor:
            return 0
        self._pending = {k + shift: v for k, v in self._pending.items()}
        self._refiled = tuple((k - shift, k) for k in sorted(self._pending))
        if self._has_ts:
            self._fit.shift_index(shift)
        self._id_base += shift
        if self._newest is not None:
            self._newest += shift
        self._newest_by.shift_since(self._segment_started_ns, shift)
        # This frame was on time (the anchor was not): its lag is the camera's latency.
        self._lag_base = float(recv - timeline.edge_ns(target))
        moved = ", ".join(f"{old} -> {new}" for old, new in self._refiled)
        alarms.append(SyncAlarm(
            AlarmKind.ANCHOR_SHIFT, self.camera, lowest + shift, float(shift), 0.0,
            f"camera {self.camera!r}: its anchor frame arrived late; frames refiled ({moved})",
        ))  # fmt: skip
        return shift

    # -- filing ---------------------------------------------------------------------------

    def _place(
        self,
        frame_id: int,
        uid: int,
        ts: int | None,
        recv: int,
        index: int,
        residual: float | None,
        basis: Basis,
        gaps: list[Gap],
        alarms: list[SyncAlarm],
    ) -> Assignment:
        period = self.timeline.period_ns
        edge = self.timeline.edge_ns(index)
        lag = recv - edge
        exposure = None if residual is None else edge + round(residual * period)
        final_upto = self._final_upto()
        held = self._pending.get(index) if index > final_upto else None
        earlier = self._recent.get(index) if index <= final_upto else None
        if held is not None or earlier is not None:
            other = held.uid if held is not None else earlier
            if other == uid:
                self._counts.duplicates += 1
                return Assignment(Decision.DUPLICATE, index, frame_id, uid, basis, residual, lag, exposure,
                                  f"frame id {frame_id} already filed under trigger index {index}",
                                  tuple(gaps), tuple(alarms))  # fmt: skip
            why = f"trigger index {index} is already filed with frame id {other} (this one: {uid})"
            alarms.append(SyncAlarm(AlarmKind.INDEX_COLLISION, self.camera, index, float(uid), float(other),
                                    f"camera {self.camera!r}: {why}"))  # fmt: skip
            return self._unassignable(frame_id, uid, basis, why, alarms, index=index, gaps=gaps)
        if index <= final_upto:
            self._counts.late += 1
            return Assignment(Decision.LATE, index, frame_id, uid, basis, residual, lag, exposure,
                              f"trigger index {index} was already closed as a gap", tuple(gaps),
                              tuple(alarms))  # fmt: skip
        self._pending[index] = _Filed(uid, ts)
        self._counts.filed += 1
        self._segment_filed += 1
        self._newest_by.note(recv, index)
        if self._newest is None or index > self._newest:
            self._newest = index
            self._id_base = index - uid
            if residual is not None and abs(residual) < 0.1 and ts is not None:
                self._fit.add(index, ts)
            if basis is not Basis.ANCHOR and self._lag_base is not None:
                excess = lag - self._lag_base
                if abs(excess) < period / 4:  # lateness is not latency: ignore late frames
                    self._lag_base += 0.05 * excess
            self._advance(self._newest - self.reorder_window + 1, gaps, alarms)
        return Assignment(Decision.FILED, index, frame_id, uid, basis, residual, lag, exposure, "",
                          tuple(gaps) if gaps else NO_GAPS, tuple(alarms) if alarms else NO_ALARMS)  # fmt: skip

    def _unassignable(
        self,
        frame_id: int,
        uid: int,
        basis: Basis,
        why: str,
        alarms: list[SyncAlarm],
        *,
        index: int | None,
        gaps: list[Gap] | None = None,
    ) -> Assignment:
        self._counts.unassignable += 1
        return Assignment(Decision.UNASSIGNABLE, index, frame_id, uid, basis, None, None, None, why,
                          tuple(gaps or ()), tuple(alarms))  # fmt: skip

    def _final_upto(self) -> int:
        """Every index at or below this one is decided (filed or closed as a gap)."""
        last = self._last_final
        return last[0] if last is not None else self._segment_floor - 1

    def _advance(self, below: int, gaps: list[Gap], alarms: list[SyncAlarm]) -> None:
        pending = self._pending
        for k in sorted(k for k in pending if k < below):
            self._finalize(k, pending.pop(k), gaps, alarms)

    def _flush(self, gaps: list[Gap], alarms: list[SyncAlarm]) -> None:
        for k in sorted(self._pending):
            self._finalize(k, self._pending.pop(k), gaps, alarms)

    def _finalize(
        self, index: int, filed: _Filed, gaps: list[Gap], alarms: list[SyncAlarm]
    ) -> None:
        last = self._last_final
        if last is None:
            if index > self._segment_floor:
                gaps.append(self._gap(self._segment_kind, self._segment_floor, index - 1, 0, 0,
                                      before=self._segment_before, after=(index, filed.uid)))  # fmt: skip
        else:
            self._check_run(last, index, filed, gaps, alarms)
        self._last_final = (index, filed.uid, filed.ts)
        recent = self._recent
        recent[index] = filed.uid
        if len(recent) > self.memory:
            del recent[next(iter(recent))]

    def _check_run(
        self,
        last: tuple[int, int, int | None],
        index: int,
        filed: _Filed,
        gaps: list[Gap],
        alarms: list[SyncAlarm],
    ) -> None:
        """Between two consecutive filed frames: a gap of missed pulses and/or lost frames."""
        last_index, last_uid, last_ts = last
        run = index - last_index - 1
        lost = filed.uid - last_uid - 1  # frames the counter saw that never arrived
        missed = run - lost
        if run == 0 and lost == 0:
            return
        if missed < 0:
            alarms.append(SyncAlarm(
                AlarmKind.COUNTER_AHEAD, self.camera, index, float(-missed), 0.0,
                f"camera {self.camera!r}: frame counter advanced {lost + 1} between trigger indices "
                f"{last_index} and {index}: {-missed} exposure(s) without a pulse",
            ))  # fmt: skip
            lost, missed = run, 0
        elif lost < 0:
            alarms.append(SyncAlarm(
                AlarmKind.COUNTER_BEHIND, self.camera, index, float(-lost), 0.0,
                f"camera {self.camera!r}: frame counter went from {last_uid} to {filed.uid} "
                f"between trigger indices {last_index} and {index}",
            ))  # fmt: skip
            lost, missed = 0, run
        if run == 0:
            return
        kind = (
            GapKind.MIXED
            if lost and missed
            else (GapKind.TRANSPORT_LOSS if lost else GapKind.MISSED_PULSE)
        )
        dt = None if last_ts is None or filed.ts is None else filed.ts - last_ts
        gaps.append(self._gap(kind, last_index + 1, index - 1, lost, missed, before=(last_index, last_uid),
                              after=(index, filed.uid), device_dt_ns=dt))  # fmt: skip

    def _gap(
        self,
        kind: GapKind,
        first: int,
        last: int,
        lost: int,
        missed: int,
        *,
        before: tuple[int, int] | None = None,
        after: tuple[int, int] | None = None,
        device_dt_ns: int | None = None,
    ) -> Gap:
        counts = self._counts
        counts.gaps[kind.value] += 1
        counts.frames_lost += lost
        counts.pulses_missed += missed
        basis = self._basis
        return Gap(
            self.camera, kind, first, last, lost, missed,
            before_index=None if before is None else before[0],
            before_frame_id=None if before is None else before[1],
            after_index=None if after is None else after[0],
            after_frame_id=None if after is None else after[1],
            device_dt_ns=device_dt_ns,
            basis="" if basis is None else basis.value,
        )  # fmt: skip


__all__ = [
    "NO_ALARMS",
    "NO_GAPS",
    "AssignerSnapshot",
    "Assignment",
    "Basis",
    "Decision",
    "TriggerIndexAssigner",
]
