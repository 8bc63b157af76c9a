"""Warnings that repeat at line rate, logged at most once per interval per kind.

A port that floods garbage (another instrument at the wrong baud rate, a babbling
board) would otherwise print one warning per bad frame, tens of thousands before the
error that explains them. The first of each kind is logged at once; later ones within
``interval_s`` are counted, and the next one logged says how many were suppressed.
"""

from __future__ import annotations

import logging
import threading
import time

DEFAULT_INTERVAL_S = 5.0


class RateLimitedLog:
    def __init__(self, logger: logging.Logger, interval_s: float = DEFAULT_INTERVAL_S) -> None:
        if not interval_s > 0:
            raise ValueError(f"rate-limited log interval_s must be > 0, got {interval_s!r}")
        self._logger = logger
        self._interval_s = interval_s
        self._lock = threading.Lock()
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, kind: str, message: str, *args: object) -> None:
        """Log ``message % args`` unless a ``kind`` warning was logged within the interval."""
        now = time.monotonic()
        with self._lock:
            last = self._last_logged.get(kind)
            if last is not None and now - last < self._interval_s:
                self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
                return
            self._last_logged[kind] = now
            suppressed = self._suppressed.pop(kind, 0)
        if suppressed:
            message += " (%d more like it suppressed in the last %.0f s)"
            args = (*args, suppressed, self._interval_s)
        self._logger.warning(message, *args)

    def suppressed(self, kind: str) -> int:
        with self._lock:
            return self._suppressed.get(kind, 0)
