"""Clocks of the simulated studio: the host's monotonic clock, or a manual one for tests.

Everything simulated (trigger bus, cameras) reads time through one ``SimClock`` so a
test can swap real time for a ``ManualClock`` that only moves when told to.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable


@runtime_checkable
class SimClock(Protocol):
    def now_ns(self) -> int:
        """Nanoseconds on the ``time.monotonic_ns`` scale (or a synthetic one)."""

    def add_listener(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` whenever time jumps forward (manual clocks; real time never calls)."""

    def remove_listener(self, listener: Callable[[], None]) -> None: ...


class MonotonicClock:
    """Real time: ``time.monotonic_ns``; listeners are never called (time flows by itself)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def add_listener(self, listener: Callable[[], None]) -> None:
        del listener  # nothing to announce: waiters use timeouts on real time

    def remove_listener(self, listener: Callable[[], None]) -> None:
        del listener


class ManualClock:
    """Synthetic time that moves only through ``advance_to``; never goes backwards."""

    def __init__(self, start_ns: int = 0) -> None:
        if start_ns < 0:
            raise ValueError(f"manual clock start_ns must be >= 0, got {start_ns!r}")
        self._now_ns = start_ns
        self._lock = threading.Lock()
        self._listeners: list[Callable[[], None]] = []

    def now_ns(self) -> int:
        return self._now_ns

    def advance_to(self, t_ns: int) -> None:
        if t_ns < self._now_ns:
            raise ValueError(f"manual clock cannot go back from {self._now_ns} ns to {t_ns} ns")
        if t_ns == self._now_ns:
            return
        self._now_ns = t_ns
        with self._lock:
            listeners = tuple(self._listeners)
        for listener in listeners:
            listener()

    def advance_ns(self, duration_ns: int) -> None:
        if duration_ns < 0:
            raise ValueError(
                f"manual clock advance_ns: duration_ns must be >= 0, got {duration_ns!r}"
            )
        self.advance_to(self._now_ns + duration_ns)

    def add_listener(self, listener: Callable[[], None]) -> None:
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[], None]) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)
