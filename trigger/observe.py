"""One way to observe: listeners, subscriptions and the pulse event.

Every source of events in the appliance (the simulated trigger bus, the emulators' pulse
train, the simulated TTL wire, the trigger box's input events) announces the same way:
``source.subscribe(listener)`` returns a :class:`Subscription`; ``subscription.close()``
(or leaving its ``with`` block) detaches the listener. Listeners run on the emitter's
thread and must return quickly. A listener that raises is logged (rate-limited) and
counted, never allowed to stop the emitter: a broken camera does not cut a TTL line.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Generic, Protocol, TypeVar

logger = logging.getLogger(__name__)

EventT = TypeVar("EventT")
MAX_FAILURES_KEPT = 20  # bounded: an emitter runs for hours
FAILURE_LOG_INTERVAL_S = 5.0  # repeated failures of one listener are logged at most this often


@dataclass(frozen=True)
class Pulse:
    """One TTL pulse as a shutter sees it.

    ``index`` is 0-based from the arm/start of the run; ``edge_time_ns`` is the scheduled
    rising-edge time on the pulse source's clock (``time.monotonic_ns`` for real time, the
    manual clock in tests), never the moment a loaded host got round to delivering it.
    ``delivered_ns`` is when this process received it, on the same clock, where known
    (the simulated TTL wire stamps it, so lateness is ``delivered_ns - edge_time_ns``).
    """

    index: int
    edge_time_ns: int
    delivered_ns: int | None = None

    @property
    def lateness_ns(self) -> int | None:
        return None if self.delivered_ns is None else self.delivered_ns - self.edge_time_ns


PulseListener = Callable[[Pulse], None]


class Subscription:
    """A listener's attachment to a source; ``close()`` detaches it (idempotent)."""

    def __init__(self, detach: Callable[[], None]) -> None:
        self._detach: Callable[[], None] | None = detach
        self._lock = threading.Lock()

    @property
    def active(self) -> bool:
        return self._detach is not None

    def close(self) -> None:
        with self._lock:
            detach, self._detach = self._detach, None
        if detach is not None:
            detach()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class EventSource(Protocol[EventT]):  # type: ignore[misc]
    """Anything listeners can subscribe to."""

    def subscribe(self, listener: Callable[[EventT], None]) -> Subscription: ...


class Listeners(Generic[EventT]):
    """The listener list an emitter owns: thread-safe subscribe, and an ``emit`` that survives.

    ``emit`` takes a snapshot of the listeners, calls each in subscription order, and
    records a failing listener (bounded list, rate-limited log) without stopping.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._listeners: list[Callable[[EventT], None]] = []
        self._failures: list[str] = []
        self._failure_count = 0
        self._last_logged: dict[int, float] = {}

    def subscribe(self, listener: Callable[[EventT], None]) -> Subscription:
        if not callable(listener):
            raise TypeError(f"{self.name}: a listener must be callable, got {listener!r}")
        with self._lock:
            self._listeners.append(listener)
        return Subscription(lambda: self._remove(listener))

    def _remove(self, listener: Callable[[EventT], None]) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)

    def __len__(self) -> int:
        with self._lock:
            return len(self._listeners)

    def emit(self, event: EventT) -> int:
        """Call every listener with ``event``; return how many raised."""
        with self._lock:
            listeners = tuple(self._listeners)
        failed = 0
        for listener in listeners:
            try:
                listener(event)
            except Exception as exc:
                failed += 1
                self._record_failure(listener, event, exc)
        return failed

    def _record_failure(self, listener: object, event: object, exc: Exception) -> None:
        now = time.monotonic()
        with self._lock:
            self._failure_count += 1
            if len(self._failures) < MAX_FAILURES_KEPT:
                self._failures.append(f"{event!r}: listener {listener!r} raised {exc!r}")
            last = self._last_logged.get(id(listener))
            should_log = last is None or now - last >= FAILURE_LOG_INTERVAL_S
            if should_log:
                self._last_logged[id(listener)] = now
        if should_log:
            logger.error(
                "%s: listener %r failed on %r (%d failures so far)",
                self.name,
                listener,
                event,
                self._failure_count,
                exc_info=exc,
            )

    @property
    def failure_count(self) -> int:
        with self._lock:
            return self._failure_count

    def failures(self) -> tuple[str, ...]:
        """The first ``MAX_FAILURES_KEPT`` failures, as text."""
        with self._lock:
            return tuple(self._failures)
