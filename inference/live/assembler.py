"""Collect the detections of each trigger index from every worker, with a deadline.

An index is complete when every live worker has reported it; otherwise it is finished
anyway ``deadline_ms`` after its first report (views still missing are missing). Indices
finish in trigger order: when a newer index finishes, every older one pending finishes
with it. A report for an index already finished is late (counted, dropped). A worker is
waited for while it sent detections in the last ``worker_timeout_s`` (its status messages
alone do not count: a worker still waiting for its live tap must not hold every pose up
to the deadline); a killed worker therefore delays indices only until it is declared
gone, and a restarted one counts again from its first detections.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from inference.live.detections_wire import Detections, ViewDetection, WorkerStatus

DEFAULT_DEADLINE_MS = 30.0
DEFAULT_WORKER_TIMEOUT_S = 1.0


@dataclass
class PendingIndex:
    trigger_index: int
    first_ns: int  # monotonic, on the pose server, when the first report arrived
    views: dict[str, ViewDetection] = field(default_factory=dict)
    hosts: set[str] = field(default_factory=set)
    reports: list[Detections] = field(default_factory=list)
    received_ns: list[int] = field(default_factory=list)  # wall clock, one per report


@dataclass(frozen=True)
class AssemblerCounters:
    complete: int
    partial: int  # finished at the deadline or by a newer index, some worker missing
    late: int  # reports for indices already finished
    live_hosts: tuple[str, ...]


class IndexAssembler:
    def __init__(
        self,
        *,
        deadline_ms: float = DEFAULT_DEADLINE_MS,
        worker_timeout_s: float = DEFAULT_WORKER_TIMEOUT_S,
    ) -> None:
        if not deadline_ms > 0:
            raise ValueError(f"deadline_ms must be > 0, got {deadline_ms!r}")
        if not worker_timeout_s > 0:
            raise ValueError(f"worker_timeout_s must be > 0, got {worker_timeout_s!r}")
        self.deadline_ns = int(deadline_ms * 1e6)
        self.worker_timeout_ns = int(worker_timeout_s * 1e9)
        self._pending: dict[int, PendingIndex] = {}
        self._last_seen: dict[str, int] = {}  # host -> monotonic ns of its last detections
        self._statuses: dict[str, WorkerStatus] = {}
        self._finished_up_to = -1
        self._complete = self._partial = self._late = 0

    def live_hosts(self, now_ns: int) -> set[str]:
        return {h for h, t in self._last_seen.items() if now_ns - t <= self.worker_timeout_ns}

    def status(self, now_ns: int) -> AssemblerCounters:
        return AssemblerCounters(
            self._complete, self._partial, self._late, tuple(sorted(self.live_hosts(now_ns)))
        )

    def seen(self, status: WorkerStatus, now_ns: int) -> None:
        """File a worker's status (shown in :meth:`statuses`; liveness is by detections)."""
        self._statuses[status.host] = status

    def statuses(self) -> dict[str, WorkerStatus]:
        return dict(self._statuses)

    def add(self, report: Detections, now_ns: int, wall_ns: int) -> list[PendingIndex]:
        """File one worker's report; returns the indices it finishes (oldest first)."""
        self._last_seen[report.host] = now_ns
        k = report.trigger_index
        if k <= self._finished_up_to:
            self._late += 1
            return []
        pending = self._pending.get(k)
        if pending is None:
            pending = self._pending[k] = PendingIndex(k, now_ns)
        for view in report.views:
            pending.views[view.camera] = view
        pending.hosts.add(report.host)
        pending.reports.append(report)
        pending.received_ns.append(wall_ns)
        if self.live_hosts(now_ns) <= pending.hosts:
            return self._finish_through(k, now_ns)
        return []

    def expire(self, now_ns: int) -> list[PendingIndex]:
        """The indices whose deadline has passed (and every older one)."""
        due = [k for k, p in self._pending.items() if now_ns - p.first_ns >= self.deadline_ns]
        # A pending index that is now complete because a worker was declared gone.
        live = self.live_hosts(now_ns)
        due += [k for k, p in self._pending.items() if live <= p.hosts]
        return self._finish_through(max(due), now_ns) if due else []

    def next_deadline_ns(self) -> int | None:
        if not self._pending:
            return None
        return min(p.first_ns for p in self._pending.values()) + self.deadline_ns

    def _finish_through(self, k: int, now_ns: int) -> list[PendingIndex]:
        done = sorted(i for i in self._pending if i <= k)
        live = self.live_hosts(now_ns)
        out = []
        for i in done:
            pending = self._pending.pop(i)
            if live <= pending.hosts:
                self._complete += 1
            else:
                self._partial += 1
            out.append(pending)
        self._finished_up_to = max(self._finished_up_to, k)
        return out
