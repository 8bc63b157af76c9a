"""Emulated TTL pulses on a thread, at absolute deadlines, observable by listeners.

An emulator hands ``PulseTrain.run`` a schedule (an iterator of absolute
``time.monotonic_ns()`` deadlines); the thread emits one pulse per deadline, records
when it actually emitted it and calls every subscriber with a ``Pulse`` (the index since
``run`` and the emission time: on the emulated line that is the edge). Absolute
deadlines keep the mean rate exact however late a wake-up is; lateness shows up as
jitter, as it would on a loaded host. Simulated cameras and the benchmark listen.

The thread runs ``SCHED_FIFO`` where the host allows (``trigger.realtime``), sleeps to
``SPIN_NS`` before each edge and busy-waits the rest outside the lock.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Iterator

from trigger import realtime
from trigger.observe import Listeners, Pulse, PulseListener, Subscription

log = logging.getLogger(__name__)

__all__ = ["PulseListener", "PulseTrain", "periodic_deadlines", "repeating_bursts"]

SPIN_NS = 200_000  # busy-wait the last 200 µs before an edge: a timed wait overshoots by tens of µs


def periodic_deadlines(
    start_ns: int, period_s: float, count: int | None = None, first_offset_s: float = 0.0
) -> Iterator[int]:
    """Deadlines ``start + offset + k·period`` for k = 0… (``count`` of them, or forever)."""
    ks = itertools.count() if count is None else range(count)
    for k in ks:
        yield start_ns + round((first_offset_s + k * period_s) * 1e9)


def repeating_bursts(
    start_ns: int, period_s: float, count: int, first_offset_s: float, burst_period_s: float
) -> Iterator[int]:
    """Bursts of ``count`` pulses, one burst every ``burst_period_s``, forever."""
    for k in itertools.count():
        burst_start_ns = start_ns + round(k * burst_period_s * 1e9)
        yield from periodic_deadlines(burst_start_ns, period_s, count, first_offset_s)


class PulseTrain:
    """One output line: at most one schedule at a time; ``run`` replaces the current one."""

    def __init__(self, name: str = "pulse-train") -> None:
        self._cond = threading.Condition()
        self._schedule: Iterator[int] | None = None
        self._generation = 0
        self._times_ns: list[int] = []
        self._listeners: Listeners[Pulse] = Listeners(name)
        self._closing = False
        self._priority = realtime.PulseThreadPriority(f"{name} thread")  # the thread's own
        self._last_deadline_ns: int | None = None  # the thread's own: the spin is <= 1/4 of a gap
        self._thread = threading.Thread(target=self._emit_loop, name=name, daemon=True)
        self._thread.start()

    def subscribe(self, listener: PulseListener) -> Subscription:
        """Hear every pulse (on the train's thread; return quickly)."""
        return self._listeners.subscribe(listener)

    def run(self, schedule: Iterator[int], *, keep_record: bool = False) -> None:
        """Start emitting at ``schedule``'s deadlines; the record restarts from index 0
        unless ``keep_record`` (then indices go on from the pulses already emitted)."""
        with self._cond:
            self._generation += 1
            self._schedule = schedule
            if not keep_record:
                self._times_ns = []
            self._cond.notify_all()

    def halt(self) -> None:
        """Stop emitting at once (the record of what was emitted is kept)."""
        with self._cond:
            self._generation += 1
            self._schedule = None
            self._cond.notify_all()

    @property
    def running(self) -> bool:
        """True while a schedule has deadlines left."""
        with self._cond:
            return self._schedule is not None

    @property
    def pulses_emitted(self) -> int:
        with self._cond:
            return len(self._times_ns)

    def pulse_times_ns(self) -> list[int]:
        """When each pulse since the last ``run`` was emitted (monotonic ns)."""
        with self._cond:
            return list(self._times_ns)

    def wait_for_pulses(self, count: int, timeout_s: float) -> bool:
        """Block until ``count`` pulses were emitted since the last ``run`` (False on timeout)."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self._times_ns) >= count, timeout_s)

    def wait_until_idle(self, timeout_s: float) -> bool:
        """Block until the schedule ran out or was halted (False on timeout)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._schedule is None, timeout_s)

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._schedule = None
            self._cond.notify_all()
        self._thread.join()

    def _next_pulse(self) -> Pulse | None:
        """Wait for the next deadline; the pulse to report, or None to stop."""
        while True:
            with self._cond:
                while not self._closing and self._schedule is None:
                    self._cond.wait()
                if self._closing or self._schedule is None:
                    return None
                generation = self._generation
                deadline_ns = next(self._schedule, None)
                if deadline_ns is None:
                    self._schedule = None
                    self._cond.notify_all()
                    continue
                # sleep to the spin before the edge (run/halt/close wake it), spin the rest
                gap_ns = SPIN_NS * 4 if self._last_deadline_ns is None else deadline_ns - self._last_deadline_ns
                self._last_deadline_ns = deadline_ns
                spin_ns = max(0, min(SPIN_NS, gap_ns // 4))
                self._priority.note(overdue=deadline_ns < time.monotonic_ns())
                while generation == self._generation and not self._closing:
                    remaining_s = (deadline_ns - spin_ns - time.monotonic_ns()) / 1e9
                    if remaining_s <= 0:
                        break
                    self._cond.wait(remaining_s)
                if generation != self._generation or self._closing:
                    continue  # replaced or halted while waiting: that pulse never happened
            while time.monotonic_ns() < deadline_ns:
                pass  # outside the lock: run/halt are never held up by the spin
            with self._cond:
                if generation != self._generation or self._closing:
                    continue  # halted during the last stretch
                now_ns = time.monotonic_ns()
                index = len(self._times_ns)
                self._times_ns.append(now_ns)
                self._cond.notify_all()
                return Pulse(index, now_ns)

    def _emit_loop(self) -> None:
        self._priority.start()
        try:
            while (pulse := self._next_pulse()) is not None:
                # a broken observer must not stop the line the others listen to: Listeners logs it
                self._listeners.emit(pulse)
        finally:
            self._priority.stop()
