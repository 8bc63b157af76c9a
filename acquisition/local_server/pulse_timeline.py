"""When the pulses were, on the host clock: the reference a camera's first frame anchors to.

Pulse k has its rising edge at ``first_edge_ns + k * period_ns`` on the host clock
(``time.monotonic_ns`` on a real host, the manual clock in tests). The timeline starts
from the scheduled start of the generator and follows what the host learns later: a
pulse seen on the simulated TTL wire (:meth:`note_pulse`, exact edge times) refines the
start and the period; a counting trigger box's count (:meth:`note_count`) is
authoritative: a timeline that disagrees is shifted by whole periods to agree with it.
"""

from __future__ import annotations

import math


class PulseTimeline:
    def __init__(self, first_edge_ns: int, period_ns: float) -> None:
        if not isinstance(first_edge_ns, int) or isinstance(first_edge_ns, bool):
            raise ValueError(
                f"pulse timeline first_edge_ns must be an integer, got {first_edge_ns!r}"
            )
        if not (isinstance(period_ns, int | float) and math.isfinite(period_ns) and period_ns > 0):
            raise ValueError(
                f"pulse timeline period_ns must be a finite number > 0, got {period_ns!r}"
            )
        self._first_ns = first_edge_ns
        self._period_ns = float(period_ns)
        self._seen: tuple[int, int] | None = None  # (index, edge) of the first pulse noted
        self.pulses_counted: int | None = None  # the trigger box's latest count, where it counts

    @property
    def period_ns(self) -> float:
        return self._period_ns

    @property
    def first_edge_ns(self) -> int:
        return self._first_ns

    def edge_ns(self, index: int) -> int:
        """Host-clock time of pulse ``index``'s rising edge."""
        return self._first_ns + round(index * self._period_ns)

    def index_near(self, t_ns: int) -> int:
        """The pulse whose edge is nearest ``t_ns`` (may be negative: before the first pulse)."""
        return round((t_ns - self._first_ns) / self._period_ns)

    def emitted_by(self, t_ns: int) -> int:
        """How many pulses had their edge at or before ``t_ns``."""
        return max(0, math.floor((t_ns - self._first_ns) / self._period_ns) + 1)

    def note_pulse(self, index: int, edge_ns: int) -> None:
        """A pulse whose edge time is known exactly (the simulated TTL wire stamps it):
        the timeline passes through it, with the period measured from the first one noted."""
        if index < 0:
            raise ValueError(f"pulse index must be >= 0, got {index!r}")
        if self._seen is None or index == self._seen[0]:
            self._seen = (index, edge_ns)
        else:
            first_index, first_edge = self._seen
            period = (edge_ns - first_edge) / (index - first_index)
            if period <= 0:
                later, earlier = ((index, edge_ns), (first_index, first_edge))[
                    :: 1 if index > first_index else -1
                ]
                raise ValueError(
                    f"pulse {later[0]} at {later[1]} ns is not after pulse {earlier[0]} at {earlier[1]} ns"
                )
            self._period_ns = period
        self._first_ns = edge_ns - round(index * self._period_ns)

    def note_count(self, count: int, at_ns: int) -> int:
        """The trigger box counted ``count`` pulses by host time ``at_ns`` (authoritative).

        Returns by how many pulses the timeline disagreed (0: it agreed; > 0: the timeline
        had counted more pulses than the box) after shifting it to agree.
        """
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"pulse count must be an integer >= 0, got {count!r}")
        self.pulses_counted = count
        if count == 0:
            return 0
        disagreement = self.emitted_by(at_ns) - count
        if disagreement:
            self._first_ns += round(disagreement * self._period_ns)
            if self._seen is not None:  # the noted pulse is no longer on the line
                self._seen = None
        return disagreement
