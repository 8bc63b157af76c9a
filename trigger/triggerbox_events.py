"""The trigger box's unsolicited events, queued for ``events()`` and passed to listeners.

The link's reader thread puts each event here; the driver's callers drain the queue or
wait for one kind. A gap in the box's event sequence numbers (lost frames) is noted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

from trigger.observe import Listeners, Subscription
from trigger.triggerbox_messages import Boot, BoxEvent

log = logging.getLogger(__name__)


class EventQueue:
    """Events in arrival order (the oldest dropped beyond ``max_events``)."""

    def __init__(self, port: str, max_events: int) -> None:
        self._port = port
        self._listeners: Listeners[BoxEvent] = Listeners(f"trigger box on {port}")
        self._events: deque[BoxEvent] = deque(maxlen=max_events)
        self._changed = threading.Condition()
        self._last_seq: int | None = None
        self.closed = False

    def subscribe(self, listener: Callable[[BoxEvent], None]) -> Subscription:
        return self._listeners.subscribe(listener)

    def put(self, seq: int, event: BoxEvent) -> int:
        """Queue one event and pass it to the listeners; returns how many were lost before it."""
        lost = 0
        if self._last_seq is not None and not isinstance(event, Boot):  # a boot restarts at 0
            lost = (seq - self._last_seq - 1) & 0xFF
        self._last_seq = seq
        with self._changed:
            self._events.append(event)
            self._changed.notify_all()
        self._listeners.emit(event)  # a broken listener must not end the reader thread
        return lost

    def drain(self) -> list[BoxEvent]:
        with self._changed:
            drained = list(self._events)
            self._events.clear()
        return drained

    def take(self, kind: type[BoxEvent], timeout_s: float) -> BoxEvent | None:
        """The oldest queued event of ``kind``, waiting up to ``timeout_s``; None if none came."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for event in self._events:
                    if isinstance(event, kind):
                        self._events.remove(event)
                        return event
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.closed:
                    return None
                self._changed.wait(remaining)

    def close(self) -> None:
        """Wake every waiter: no more events will come."""
        with self._changed:
            self.closed = True
            self._changed.notify_all()
