"""A bounded, thread-safe list of a generator's errors, for ``status().errors``.

A generator runs for hours and errors can come from several threads (the trigger box's
reader and heartbeat): the first ``max_kept`` are kept word for word, the rest counted,
so memory stays bounded and the operator still sees how many there were.
"""

from __future__ import annotations

import threading

MAX_ERRORS_KEPT = 20


class ErrorLog:
    def __init__(self, max_kept: int = MAX_ERRORS_KEPT) -> None:
        if not isinstance(max_kept, int) or max_kept < 1:
            raise ValueError(f"error log max_kept must be an integer >= 1, got {max_kept!r}")
        self._max_kept = max_kept
        self._lock = threading.Lock()
        self._kept: list[str] = []
        self._count = 0

    def add(self, message: str) -> None:
        with self._lock:
            self._count += 1
            if len(self._kept) < self._max_kept:
                self._kept.append(message)

    def replace(self, messages: list[str]) -> None:
        """Forget what was logged and keep ``messages`` (a device's own error queue, re-read)."""
        with self._lock:
            self._kept = list(messages[: self._max_kept])
            self._count = len(messages)

    @property
    def count(self) -> int:
        with self._lock:
            return self._count

    def entries(self) -> tuple[str, ...]:
        """The kept errors, plus one line saying how many more were not kept."""
        with self._lock:
            more = self._count - len(self._kept)
            return tuple(self._kept) + ((f"... and {more} more errors",) if more else ())
