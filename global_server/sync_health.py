"""Live sync health: per trigger index, did every camera deliver, and how tightly in time.

The local servers report their filed frames (trigger index, clock-corrected exposure
time, host receive time, unwrapped device frame id) and their gap records; the global
server feeds them here and calls :meth:`SyncHealth.advance` with the time. An index is
*final* once ``frame_wait_ms`` has passed since its pulse's edge (indices are finalised in
batches, at most ``CHECK_NS`` = 100 ms later than that): a camera without a
frame for it then raises a missing-frame alarm (once per run of missing indices), and
the spread of the delivered cameras' exposure times is checked against
``skew_alarm_ms``. An index *retires* from the bounded window ``window`` pulses later;
a missing frame that no gap record explained by then counts as unexplained. Cameras
that deliver nothing for ``stall_timeout_s`` while pulses run are stalled: counted from
a camera's newest frame, or, for one that has delivered nothing yet, from the advance
that first took in any frame (see :meth:`SyncHealth._check_stalls`); a device
frame counter that got ahead of the pulses, or stays behind them by more than the
missed pulses its gap records explain (for ``gap_report_timeout_s``), raises an alarm.

Everything per index is a row of (window × cameras) NumPy arrays, and work is done in
batches of indices, so the cost per trigger index at 62 cameras is a few µs (see
benchmarks/sync_health_bench.py). Memory is fixed by ``window`` and the camera count.
Pure: no sockets, no clocks read, no imports from the CLI.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from acquisition.local_server.pulse_timeline import PulseTimeline
from acquisition.local_server.sync_records import AlarmKind, Gap, GapKind, SyncAlarm
from acquisition.rig_model import SyncSettings

_MISSED_KINDS = (GapKind.MISSED_PULSE, GapKind.MIXED)
_NO_ALARMS: tuple[SyncAlarm, ...] = ()
_NEVER = np.iinfo(np.int64).min  # the receive time of a camera that has delivered nothing


@dataclass(frozen=True)
class CameraSyncHealth:
    name: str
    frames: int  # distinct trigger indices delivered
    late: int  # frames that arrived after their index was final
    last_index: int | None
    lag_ms: float | None  # host receive time less the pulse's edge (smoothed)
    drift_ppm: float | None  # of its clock fit, as its local server reports it
    gaps: dict[str, int]  # gap records per GapKind value
    gap_indices: int  # indices covered by its gap records
    missing: int  # final indices without a frame
    unexplained: int  # retired indices without a frame and without a gap record
    stalled: bool


@dataclass(frozen=True)
class IndexHealth:
    index: int
    final: bool
    delivered: tuple[str, ...]
    missing: tuple[str, ...]
    explained: tuple[str, ...]  # the missing ones a gap record accounts for
    spread_ns: float | None  # max - min clock-corrected exposure of the delivered cameras


@dataclass(frozen=True)
class SyncSnapshot:
    final_upto: int  # every index up to this one is final (-1: none yet)
    cameras: tuple[CameraSyncHealth, ...]
    spread_p50_ns: float | None  # over the final indices still in the window
    spread_max_ns: float | None
    session_spread: SpreadStats  # over every index finalised this session
    out_of_window: int  # frames too far ahead of the final index to be kept
    alarms: dict[str, int]  # alarms raised so far, per AlarmKind value
    recent_alarms: tuple[SyncAlarm, ...]


@dataclass(frozen=True)
class SpreadStats:
    """Exposure spread over a session's finalised indices with two or more timed cameras.

    The quantiles come from a log-binned histogram (bins 1 % wide above 1 µs), so they are
    within 1 % of the exact ones; ``max_ns`` is exact."""

    indices: int
    p50_ns: float | None
    p99_ns: float | None
    max_ns: float | None


class _SpreadHistogram:
    """Session-long spread statistics in fixed memory: the window forgets retired indices."""

    FLOOR_NS = 1_000.0  # bin 0 holds every spread below 1 µs
    RATIO = 1.01
    BINS = 1 + int(np.ceil(np.log(1e11 / FLOOR_NS) / np.log(RATIO)))  # up to 100 s

    def __init__(self) -> None:
        self._counts = np.zeros(self.BINS, np.int64)
        self._min = np.inf
        self._max = -np.inf

    def add(self, spreads: np.ndarray) -> None:
        spreads = spreads[~np.isnan(spreads)]
        if not len(spreads):
            return
        scaled = np.maximum(spreads, self.FLOOR_NS) / self.FLOOR_NS
        bins = np.where(
            spreads < self.FLOOR_NS, 0, 1 + np.floor(np.log(scaled) / np.log(self.RATIO))
        )
        self._counts += np.bincount(
            np.minimum(bins, self.BINS - 1).astype(np.int64), minlength=self.BINS
        )
        self._min = min(self._min, float(spreads.min()))
        self._max = max(self._max, float(spreads.max()))

    def stats(self) -> SpreadStats:
        n = int(self._counts.sum())
        if n == 0:
            return SpreadStats(0, None, None, None)
        return SpreadStats(n, self._quantile(0.5, n), self._quantile(0.99, n), self._max)

    def _quantile(self, q: float, n: int) -> float:
        b = int(np.searchsorted(np.cumsum(self._counts), max(1, int(np.ceil(q * n)))))
        if b == 0:
            centre = self.FLOOR_NS / 2
        else:  # the geometric centre of [FLOOR * RATIO**(b-1), FLOOR * RATIO**b)
            centre = self.FLOOR_NS * self.RATIO ** (b - 0.5)
        return float(min(max(centre, self._min), self._max))


class SyncHealth:
    """Sync health of one session's cameras (in the rig's order)."""

    # Stall and counter checks have second-scale thresholds: ten a second is plenty.
    CHECK_NS = 100_000_000
    FINALIZE_BATCH = 16  # indices finalised together at most this late (or CHECK_NS)
    MAX_QUEUED = 65_536  # frames queued by record_frames before they are taken in regardless

    def __init__(
        self,
        cameras: Sequence[str],
        timeline: PulseTimeline,
        settings: SyncSettings | None = None,
        *,
        window: int = 4096,
        keep_alarms: int = 256,
    ) -> None:
        names = list(cameras)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"sync health needs a list of camera names, got {cameras!r}")
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(
                f"sync health camera names must be unique, got {', '.join(map(repr, twice))} twice"
            )
        self.settings = settings = settings or SyncSettings()
        self.timeline = timeline
        period_s = timeline.period_ns / 1e9
        needed = (settings.frame_wait_ms / 1e3 + settings.gap_report_timeout_s) / period_s
        if not isinstance(window, int) or window < 2 * needed:
            raise ValueError(
                f"sync health window must be an integer >= {int(np.ceil(2 * needed))} pulses "
                f"(twice frame_wait_ms + gap_report_timeout_s), got {window!r}"
            )
        self.names = tuple(names)
        self._column = {n: i for i, n in enumerate(names)}
        n, w = len(names), window
        self.window = w
        self._delivered = np.zeros((w, n), bool)
        self._explained = np.zeros((w, n), bool)
        self._offset = np.full((w, n), np.nan)  # exposure - pulse edge, ns
        self._spread = np.full(w, np.nan)
        self._session_spread = _SpreadHistogram()
        self._base = 0  # lowest index in the window
        self._final = -1  # every index up to this is final
        self._frames = np.zeros(n, np.int64)
        self._late = np.zeros(n, np.int64)
        self._missing = np.zeros(n, np.int64)
        self._unexplained = np.zeros(n, np.int64)
        self._gap_indices = np.zeros(n, np.int64)
        self._gap_records = np.zeros((n, len(GapKind)), np.int64)
        self._last_index = np.full(n, -1, np.int64)
        self._last_recv = np.full(n, _NEVER, np.int64)
        self._lag = np.full(n, np.nan)
        self._drift = np.full(n, np.nan)
        self._was_missing = np.zeros(n, bool)
        self._stalled = np.zeros(n, bool)
        self._counter_base = np.full(
            (n, 2), -1, np.int64
        )  # (index, frame id) of a segment's first frame
        self._counter_newest = np.full((n, 2), -1, np.int64)
        self._missed_explained = np.zeros(
            n, np.int64
        )  # missed pulses in gap records since the base
        self._behind_since = np.full(n, -1, np.int64)
        self._ahead = np.zeros(n, bool)
        self._future: list[Gap] = []  # gap records reaching past the window
        self._out_of_window = 0
        self._alarm_counts = {k.value: 0 for k in AlarmKind}
        self._recent_alarms: deque[SyncAlarm] = deque(maxlen=keep_alarms)
        self._started_ns: int | None = None  # now_ns of the advance that first took in frames
        self._pulse_total: int | None = None  # set by end_pulses: the generator stopped
        self._checked_ns: int | None = None  # last stall/counter check (they run every CHECK_NS)
        self._queue: list[
            tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]
        ] = []
        self._queued = 0
        self._alarms_pending: list[SyncAlarm] = []  # raised while taking in a full queue

    # -- input -----------------------------------------------------------------------------

    def record_frames(
        self,
        camera: str | Sequence[str] | np.ndarray,
        index: Sequence[int] | np.ndarray,
        exposure_ns: Sequence[float] | np.ndarray,
        receive_ns: Sequence[int] | np.ndarray,
        frame_id: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Filed frames: one camera name for all rows, or one name (or column number) per
        row. ``exposure_ns`` may be NaN where a camera has no timestamps; ``frame_id`` is
        the unwrapped device frame id (enables the counter checks).

        Frames are queued and taken in by the next :meth:`advance` (or any query), in
        one vectorised pass however many calls brought them; their alarms come from there.
        """
        k = np.asarray(index, dtype=np.int64).ravel()
        cols = self._columns(camera, len(k))
        exposure = np.asarray(exposure_ns, dtype=np.float64).ravel()
        recv = np.asarray(receive_ns, dtype=np.int64).ravel()
        if not len(exposure) == len(recv) == len(k):
            raise ValueError(
                f"record_frames needs one exposure and receive time per index, got {len(k)} indices, "
                f"{len(exposure)} exposures and {len(recv)} receive times"
            )
        uid = None if frame_id is None else np.asarray(frame_id, dtype=np.int64).ravel()
        if uid is not None and len(uid) != len(k):
            raise ValueError(
                f"record_frames needs one frame id per index, got {len(uid)} for {len(k)}"
            )
        if len(k) == 0:
            return
        if k.min() < 0:
            raise ValueError(f"trigger indices must be >= 0, got {int(k.min())}")
        self._queue.append((cols, k, exposure, recv, uid))
        self._queued += len(k)
        if self._queued >= self.MAX_QUEUED:
            self._alarms_pending.extend(self._take_in())

    def _absorb(self) -> None:
        """Take in queued frames now (their alarms wait for the next advance)."""
        if self._queue:
            self._alarms_pending.extend(self._take_in())

    def _take_in(self) -> list[SyncAlarm]:
        """Apply the queued frames (one pass over all of them)."""
        queue, self._queue, self._queued = self._queue, [], 0
        if not queue:
            return []
        if len(queue) == 1:
            cols, k, exposure, recv, uid_one = queue[0]
            with_ids = [] if uid_one is None else [(cols, k, uid_one)]
        else:
            cols = np.concatenate([q[0] for q in queue])
            k = np.concatenate([q[1] for q in queue])
            exposure = np.concatenate([q[2] for q in queue])
            recv = np.concatenate([q[3] for q in queue])
            with_ids = [(q[0], q[1], q[4]) for q in queue if q[4] is not None]
        n = len(self.names)
        edge = self.timeline.first_edge_ns + np.round(k * self.timeline.period_ns)
        k_low, k_high = int(k.min()), int(k.max())
        if k_low <= self._final:
            self._late += np.bincount(cols[k <= self._final], minlength=n)
        if k_low >= self._base and k_high < self._base + self.window:
            slots, lc, offsets = k % self.window, cols, exposure - edge
        else:
            live = (k >= self._base) & (k < self._base + self.window)
            self._out_of_window += int(np.sum(k >= self._base + self.window))
            slots, lc, offsets = k[live] % self.window, cols[live], (exposure - edge)[live]
        new = ~self._delivered[slots, lc]
        self._delivered[slots, lc] = True
        self._offset[slots, lc] = offsets
        self._frames += np.bincount(lc[new], minlength=n)
        np.maximum.at(self._last_index, cols, k)
        np.maximum.at(self._last_recv, cols, recv)
        counts = np.bincount(cols, minlength=n)
        seen = counts > 0
        mean_lag = np.bincount(cols, weights=(recv - edge), minlength=n)[seen] / counts[seen]
        old = self._lag[seen]
        self._lag[seen] = np.where(np.isnan(old), mean_lag, 0.9 * old + 0.1 * mean_lag)
        self._stalled[seen] = False
        if not with_ids:
            return []
        if len(with_ids) == 1:
            c_ids, k_ids, uid = with_ids[0]
        else:
            c_ids = np.concatenate([w[0] for w in with_ids])
            k_ids = np.concatenate([w[1] for w in with_ids])
            uid = np.concatenate([w[2] for w in with_ids])
        return self._check_counters_ahead(c_ids, k_ids, uid)

    def record_gap(self, gap: Gap) -> None:
        """A local server's gap record: its indices are explained, its counts kept."""
        self._absorb()
        c = self._column_of(gap.camera)
        kind_col = list(GapKind).index(gap.kind)
        self._gap_records[c, kind_col] += 1
        self._gap_indices[c] += gap.length
        base_index = self._counter_base[c, 0]
        if gap.kind in _MISSED_KINDS and base_index >= 0 and gap.first_index > base_index:
            self._missed_explained[c] += gap.pulses_missed
        elif gap.kind is GapKind.DISCONNECTED and gap.last_index >= base_index:
            self._counter_base[c] = -1  # the counter restarted: the next frames set a new base
            self._counter_newest[c] = -1
            self._missed_explained[c] = 0
        self._explain(c, gap.first_index, gap.last_index)
        if gap.last_index >= self._base + self.window:
            self._future.append(gap)

    def note_drift(self, camera: str, drift_ppm: float) -> None:
        self._drift[self._column_of(camera)] = float(drift_ppm)

    def note_pulse_count(self, count: int, at_ns: int) -> tuple[SyncAlarm, ...]:
        """The trigger box's (authoritative) count: a camera with a frame at or past it is ahead."""
        self._absorb()
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"pulse count must be an integer >= 0, got {count!r}")
        ahead = np.flatnonzero((self._last_index >= count) & (self._last_recv <= at_ns))
        alarms = [
            SyncAlarm(
                AlarmKind.COUNTER_AHEAD, self.names[c], int(self._last_index[c]),
                float(self._last_index[c] + 1 - count), 0.0,
                f"camera {self.names[c]!r} delivered trigger index {int(self._last_index[c])}, "
                f"but the trigger box had counted {count} pulses",
            )
            for c in ahead
        ]  # fmt: skip
        return self._raise(alarms)

    # -- time -----------------------------------------------------------------------------

    def advance(self, now_ns: int) -> tuple[SyncAlarm, ...]:
        """Finalise the indices whose frames are overdue at ``now_ns``; check stalls and counters."""
        s = self.settings
        wait_ns = round(s.frame_wait_ms * 1e6)
        final = self.timeline.emitted_by(now_ns - wait_ns) - 1
        if self._pulse_total is not None:
            final = min(final, self._pulse_total - 1)
        due_ns = self._checked_ns is None or now_ns - self._checked_ns >= self.CHECK_NS
        # Work in batches (every CHECK_NS, or FINALIZE_BATCH indices due): the NumPy work per
        # call is the same for 1 index or 30, and nothing waits more than CHECK_NS longer.
        if not due_ns and final - self._final < self.FINALIZE_BATCH:
            return _NO_ALARMS
        alarms = self._alarms_pending + self._take_in()
        self._alarms_pending = []
        if self._started_ns is None and self._last_recv.max() > _NEVER:
            # On this clock, when the first frames were heard: no frame can be heard sooner
            # than its host's young-segment hold (reorder_window_pulses - 1 periods) after
            # its receive time, so the first frame's receive time is no reference for a
            # camera whose first frames are merely a moment behind (another host's, say).
            self._started_ns = now_ns
        if final > self._final:
            while final > self._final:  # in steps that never overrun the window
                upto = min(final, self._base + self.window - 1)
                self._finalize(self._final + 1, upto, alarms)
                self._final = upto
                self._retire(self._final + 1 - self.window // 2)
        if due_ns:
            self._checked_ns = now_ns
            self._check_stalls(now_ns, alarms)
            self._check_counters_behind(now_ns, alarms)
        return self._raise(alarms) if alarms else _NO_ALARMS

    def end_pulses(self, pulses_emitted: int) -> None:
        """The generator stopped after ``pulses_emitted`` pulses: no index past them is
        awaited, and a camera is no longer stalled for want of frames."""
        if not isinstance(pulses_emitted, int) or pulses_emitted < 0:
            raise ValueError(f"pulses_emitted must be an integer >= 0, got {pulses_emitted!r}")
        self._pulse_total = pulses_emitted

    def close(self, pulses_emitted: int) -> tuple[SyncAlarm, ...]:
        """End of session: every index below ``pulses_emitted`` final, then all retired."""
        self.end_pulses(pulses_emitted)
        alarms = self._alarms_pending + self._take_in()
        self._alarms_pending = []
        while pulses_emitted - 1 > self._final:
            upto = min(pulses_emitted - 1, self._base + self.window - 1)
            self._finalize(self._final + 1, upto, alarms)
            self._final = upto
            self._retire(self._final + 1 - self.window // 2)
        self._retire(self._final + 1)
        return self._raise(alarms)

    # -- output ----------------------------------------------------------------------------

    def index_health(self, index: int) -> IndexHealth:
        self._absorb()
        if not self._base <= index < self._base + self.window:
            raise ValueError(
                f"trigger index {index} is outside the sync-health window "
                f"{self._base}..{self._base + self.window - 1}"
            )
        slot = index % self.window
        delivered = self._delivered[slot]
        offsets = self._offset[slot][delivered & ~np.isnan(self._offset[slot])]
        return IndexHealth(
            index=index,
            final=index <= self._final,
            delivered=tuple(self.names[c] for c in np.flatnonzero(delivered)),
            missing=tuple(self.names[c] for c in np.flatnonzero(~delivered)),
            explained=tuple(
                self.names[c] for c in np.flatnonzero(~delivered & self._explained[slot])
            ),
            spread_ns=float(offsets.max() - offsets.min()) if len(offsets) >= 2 else None,
        )

    def snapshot(self) -> SyncSnapshot:
        self._absorb()
        lo = max(self._base, self._final + 1 - self.window)
        spreads = (
            self._spread[np.arange(lo, self._final + 1) % self.window]
            if self._final >= lo
            else np.empty(0)
        )
        spreads = spreads[~np.isnan(spreads)]
        kinds = [k.value for k in GapKind]
        cameras = tuple(
            CameraSyncHealth(
                name=name,
                frames=int(self._frames[c]),
                late=int(self._late[c]),
                last_index=int(self._last_index[c]) if self._last_index[c] >= 0 else None,
                lag_ms=None if np.isnan(self._lag[c]) else float(self._lag[c]) / 1e6,
                drift_ppm=None if np.isnan(self._drift[c]) else float(self._drift[c]),
                gaps=dict(zip(kinds, self._gap_records[c].tolist(), strict=True)),
                gap_indices=int(self._gap_indices[c]),
                missing=int(self._missing[c]),
                unexplained=int(self._unexplained[c]),
                stalled=bool(self._stalled[c]),
            )
            for c, name in enumerate(self.names)
        )
        return SyncSnapshot(
            final_upto=self._final,
            cameras=cameras,
            spread_p50_ns=float(np.median(spreads)) if len(spreads) else None,
            spread_max_ns=float(spreads.max()) if len(spreads) else None,
            session_spread=self._session_spread.stats(),
            out_of_window=self._out_of_window,
            alarms=dict(self._alarm_counts),
            recent_alarms=tuple(self._recent_alarms),
        )

    # -- internals --------------------------------------------------------------------------

    def _column_of(self, camera: str) -> int:
        try:
            return self._column[camera]
        except KeyError:
            raise ValueError(
                f"unknown camera {camera!r} (this session has {len(self.names)} cameras)"
            ) from None

    def _columns(self, camera: str | Sequence[str] | np.ndarray, rows: int) -> np.ndarray:
        if isinstance(camera, str):
            return np.full(rows, self._column_of(camera), np.int64)
        cols = np.asarray(camera)
        if cols.dtype.kind in "iu":
            if len(cols) and (cols.min() < 0 or cols.max() >= len(self.names)):
                raise ValueError(
                    f"camera columns must be within 0..{len(self.names) - 1}, got {cols.min()}..{cols.max()}"
                )
            cols = cols.astype(np.int64)
        else:
            cols = np.array([self._column_of(str(c)) for c in cols], np.int64)
        if len(cols) != rows:
            raise ValueError(
                f"record_frames needs one camera per index, got {len(cols)} cameras for {rows} indices"
            )
        return cols

    def _explain(self, c: int, first: int, last: int) -> None:
        lo, hi = max(first, self._base), min(last, self._base + self.window - 1)
        if lo <= hi:
            self._explained[np.arange(lo, hi + 1) % self.window, c] = True

    def _finalize(self, first: int, last: int, alarms: list[SyncAlarm]) -> None:
        if last < first:
            return
        ks = np.arange(first, last + 1)
        slots = ks % self.window
        delivered = self._delivered[slots]
        missing = ~delivered
        self._missing += missing.sum(axis=0)
        # a missing-frame alarm at the start of each run of missing indices
        previous = np.vstack([self._was_missing[None, :], missing[:-1]])
        for row, c in zip(*np.nonzero(missing & ~previous), strict=True):
            k = int(ks[row])
            explained = bool(self._explained[slots[row], c])
            alarms.append(SyncAlarm(
                AlarmKind.MISSING_FRAME, self.names[c], k, 1.0, 0.0,
                f"camera {self.names[c]!r} has no frame for trigger index {k}"
                + (" (a gap record explains it)" if explained else ""),
            ))  # fmt: skip
        self._was_missing = missing[-1].copy()
        offsets = self._offset[slots]
        timed = delivered & ~np.isnan(offsets)
        high = np.where(timed, offsets, -np.inf).max(axis=1)
        low = np.where(timed, offsets, np.inf).min(axis=1)
        spread = np.where(timed.sum(axis=1) >= 2, high - low, np.nan)
        self._spread[slots] = spread
        self._session_spread.add(spread)
        threshold = self.settings.skew_alarm_ms * 1e6
        for row in np.flatnonzero(spread > threshold):
            row_offsets = np.where(timed[row], offsets[row], np.nan)
            c = int(np.nanargmax(np.abs(row_offsets - np.nanmedian(row_offsets))))
            k = int(ks[row])
            alarms.append(SyncAlarm(
                AlarmKind.SKEW, self.names[c], k, float(spread[row]), threshold,
                f"trigger index {k}: exposures spread {spread[row] / 1e6:.3f} ms across cameras "
                f"(alarm above {self.settings.skew_alarm_ms:g} ms); farthest from the median: {self.names[c]!r}",
            ))  # fmt: skip

    def _retire(self, below: int) -> None:
        """Drop indices below ``below`` from the window, counting unexplained missing frames."""
        below = min(below, self._final + 1)
        if below <= self._base:
            return
        ks = np.arange(self._base, below)[-self.window :]
        slots = ks % self.window
        self._unexplained += (~self._delivered[slots] & ~self._explained[slots]).sum(axis=0)
        self._delivered[slots] = False
        self._explained[slots] = False
        self._offset[slots] = np.nan
        self._spread[slots] = np.nan
        self._base = below
        if self._future:
            reaching = [g for g in self._future if g.last_index >= self._base + self.window]
            for g in self._future:
                self._explain(self._column[g.camera], g.first_index, g.last_index)
            self._future = reaching

    def _check_stalls(self, now_ns: int, alarms: list[SyncAlarm]) -> None:
        if self._started_ns is None:
            return
        timeout_ns = round(self.settings.stall_timeout_s * 1e9)
        # a camera's newest frame (its receive time), else when the session's first frames were heard
        since = np.where(self._last_recv > _NEVER, self._last_recv, self._started_ns)
        emitted_now = self.timeline.emitted_by(now_ns)
        if self._pulse_total is not None:
            emitted_now = min(emitted_now, self._pulse_total)
        running = emitted_now > self.timeline.emitted_by(now_ns - timeout_ns)
        stalled = (now_ns - since > timeout_ns) & running
        for c in np.flatnonzero(stalled & ~self._stalled):
            quiet_s = (now_ns - int(since[c])) / 1e9
            alarms.append(SyncAlarm(
                AlarmKind.STALLED, self.names[c], int(self._last_index[c]) if self._last_index[c] >= 0 else None,
                quiet_s, self.settings.stall_timeout_s,
                f"camera {self.names[c]!r} has delivered nothing for {quiet_s:.1f} s "
                f"(alarm after {self.settings.stall_timeout_s:g} s) while pulses run",
            ))  # fmt: skip
        self._stalled |= stalled

    def _check_counters_ahead(
        self, cols: np.ndarray, k: np.ndarray, uid: np.ndarray
    ) -> tuple[SyncAlarm, ...]:
        if len(uid) != len(k):
            raise ValueError(
                f"record_frames needs one frame id per index, got {len(uid)} for {len(k)}"
            )
        order = np.lexsort((k, cols))
        cols, k, uid = cols[order], k[order], uid[order]
        first = np.r_[True, cols[1:] != cols[:-1]]
        last = np.r_[cols[1:] != cols[:-1], True]
        tol = self.settings.counter_tolerance_frames
        alarms: list[SyncAlarm] = []
        for i_first, i_last in zip(np.flatnonzero(first), np.flatnonzero(last), strict=True):
            c = int(cols[i_first])
            base = self._counter_base[c]
            newest = self._counter_newest[c]
            if base[0] < 0 or (
                k[i_first] > newest[0] and uid[i_first] < newest[1]
            ):  # first frame, or the counter restarted
                base[:] = (k[i_first], uid[i_first])
                self._missed_explained[c] = 0
                self._ahead[c] = False
            if k[i_last] > newest[0]:
                newest[:] = (k[i_last], uid[i_last])
            ahead = int((newest[1] - base[1]) - (newest[0] - base[0]))
            if ahead > tol and not self._ahead[c]:
                alarms.append(SyncAlarm(
                    AlarmKind.COUNTER_AHEAD, self.names[c], int(newest[0]), float(ahead), float(tol),
                    f"camera {self.names[c]!r}: device frame counter {ahead} ahead of the pulses "
                    f"at trigger index {int(newest[0])} (exposures without a pulse)",
                ))  # fmt: skip
            self._ahead[c] = ahead > tol
        return alarms

    def _check_counters_behind(self, now_ns: int, alarms: list[SyncAlarm]) -> None:
        base, newest = self._counter_base, self._counter_newest
        known = base[:, 0] >= 0
        behind = (newest[:, 0] - base[:, 0]) - (newest[:, 1] - base[:, 1]) - self._missed_explained
        over = known & (behind > self.settings.counter_tolerance_frames)
        self._behind_since[~over] = -1
        start = over & (self._behind_since < 0)
        self._behind_since[start] = now_ns
        timeout_ns = round(self.settings.gap_report_timeout_s * 1e9)
        due = over & (self._behind_since >= 0) & (now_ns - self._behind_since >= timeout_ns)
        for c in np.flatnonzero(due):
            alarms.append(SyncAlarm(
                AlarmKind.COUNTER_BEHIND, self.names[c], int(newest[c, 0]), float(behind[c]),
                float(self.settings.counter_tolerance_frames),
                f"camera {self.names[c]!r}: device frame counter {int(behind[c])} behind the pulses at "
                f"trigger index {int(newest[c, 0])}, beyond the missed pulses its gap records explain",
            ))  # fmt: skip
            self._behind_since[c] = np.iinfo(np.int64).max // 2  # once per episode

    def _raise(self, alarms: list[SyncAlarm]) -> tuple[SyncAlarm, ...]:
        for alarm in alarms:
            self._alarm_counts[alarm.kind.value] += 1
            self._recent_alarms.append(alarm)
        return tuple(alarms) if alarms else _NO_ALARMS
