"""One simulated camera's stream of a simulated local server: its frame counter, the
sync record each pulse gives it (with its faults applied) and the gaps it leaves."""

from __future__ import annotations

from collections.abc import Sequence

from acquisition.local_server.sim_faults import Fault, FaultKind
from acquisition.local_server.sync_records import Gap, GapKind
from acquisition.manifest import CameraManifest
from global_server.protocol import messages as m


class SimCameraStream:
    """One simulated camera's counters; driven by the pulse thread only (under the server's lock)."""

    def __init__(self, name: str, faults: Sequence[Fault]) -> None:
        self.name = name
        self.drop = {f.index for f in faults if f.kind is FaultKind.DROP}
        self.miss = {f.index for f in faults if f.kind is FaultKind.MISS}
        self.late = {f.index for f in faults if f.kind is FaultKind.LATE}
        drift = [f.index for f in faults if f.kind is FaultKind.DRIFT]
        self.drift_ppm = float(drift[-1]) if drift else 0.0
        self.frame_id = 0
        self.received = 0
        self.last_index: int | None = None
        self.first_edge_ns: int | None = None
        self.gaps: list[Gap] = []
        self.open_gap: tuple[int, int, int] | None = None  # (first, frames lost, pulses missed)

    def answer(
        self, index: int, edge_time_ns: int, host_time_ns: int
    ) -> tuple[m.SyncRecord | None, Gap | None]:
        """The sync record pulse ``index`` gives (None: missed or dropped) and the gap it closes."""
        if self.first_edge_ns is None:
            self.first_edge_ns = edge_time_ns
        if index in self.miss:
            self.note_missing(index, lost=False)
            return None, None
        self.frame_id += 1
        if index in self.drop:
            self.note_missing(index, lost=True)
            return None, None
        gap = self.close_gap(index - 1, index)
        device = int(
            self.first_edge_ns + (edge_time_ns - self.first_edge_ns) * (1 + self.drift_ppm * 1e-6)
        )
        record = m.SyncRecord(self.name, index, self.frame_id, host_time_ns, device, edge_time_ns)
        self.received += 1
        self.last_index = index
        return record, gap

    def finish(self, end: int) -> Gap | None:
        """At stop: the gap still open, or the pulses after the last frame up to ``end``."""
        if self.open_gap is not None:
            return self.close_gap(end, None)
        if self.last_index is not None and self.last_index < end:
            self.note_missing(self.last_index + 1, lost=False)
            return self.close_gap(end, None)
        return None

    def note_missing(self, index: int, lost: bool) -> None:
        first, frames_lost, missed = self.open_gap or (index, 0, 0)
        self.open_gap = (first, frames_lost + lost, missed + (not lost))

    def close_gap(self, last: int, after: int | None) -> Gap | None:
        if self.open_gap is None:
            return None
        first, lost, missed = self.open_gap
        self.open_gap = None
        kind = (
            GapKind.MIXED
            if lost and missed
            else GapKind.TRANSPORT_LOSS
            if lost
            else GapKind.MISSED_PULSE
        )
        if after is None:
            kind = GapKind.UNDELIVERED
        gap = Gap(
            self.name,
            kind,
            first,
            last,
            lost,
            missed,
            before_index=first - 1 if first else None,
            after_index=after,
        )
        self.gaps.append(gap)
        return gap

    def telemetry(self) -> m.CameraTelemetry:
        return m.CameraTelemetry(
            camera=self.name,
            frames=self.received,
            frames_per_s=0.0,
            lost=0,
            gaps=len(self.gaps),
            last_trigger_index=self.last_index,
            queue_depth=0,
            health="ok (simulated)",
            drift_ppm=self.drift_ppm if self.first_edge_ns is not None else None,
        )

    def manifest(self, expected: int) -> CameraManifest:
        return CameraManifest(
            self.name, f"SIM-{self.name}", "sim", {}, expected, self.received, gaps=tuple(self.gaps)
        )


def gap_record(gap: Gap) -> m.GapRecord:
    """A gap as the wire's ``sync_records`` message carries it."""
    return m.GapRecord(
        gap.camera,
        gap.kind.value,
        gap.first_index,
        gap.last_index,
        f"{gap.frames_lost} lost, {gap.pulses_missed} missed",
    )
