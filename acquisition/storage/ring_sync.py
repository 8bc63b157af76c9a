"""Durability of one camera's ring: ``fdatasync`` of its data and index files on demand and
every ``interval_s`` from a thread of its own, and the seq below which every record is durable
(published in the ring's live counters as ``synced_seq``)."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

from acquisition.storage.ring_files import RingFiles


class RingSyncer:
    """``sync_point`` returns (next seq, data fd, index fd) as of now, under the writer's lock
    (data fd < 0 once the writer closed); ``on_error`` hears a background sync that failed
    (the next interval tries again)."""

    def __init__(self, camera: str, files: RingFiles, interval_s: float,
                 sync_point: Callable[[], tuple[int, int, int]],
                 on_error: Callable[[OSError], None]) -> None:
        self._files = files
        self._interval_s = interval_s
        self._sync_point = sync_point
        self._on_error = on_error
        self._synced = threading.Condition()
        self.synced_seq = int(files.live["synced_seq"][0])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"ring-sync-{camera}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """End the background syncs (the caller makes the final one)."""
        self._stop.set()
        self._thread.join()

    def _loop(self) -> None:
        while not self._stop.wait(self._interval_s):
            try:
                self.sync()
            except OSError as exc:
                self._on_error(exc)

    def sync(self) -> int:
        """fdatasync data and index; returns the seq below which every record is durable."""
        upto, fd, index_fd = self._sync_point()
        if fd < 0:
            return self.synced_seq
        os.fdatasync(fd)
        os.fdatasync(index_fd)
        with self._synced:
            if upto > self.synced_seq:
                self.synced_seq = upto
                if self._files.live is not None:
                    self._files.live["synced_seq"] = upto
            self._synced.notify_all()
        return self.synced_seq

    def wait_durable(self, seq: int, timeout_s: float) -> bool:
        """Block until record ``seq`` is synced (True) or the timeout passes (False)."""
        with self._synced:
            return self._synced.wait_for(lambda: self.synced_seq > seq, timeout_s)
