"""The encode-and-write pool: frames leave the grab threads here and reach the ring buffer.

Grab threads copy each frame into a page-aligned buffer of their camera's
:class:`BufferPool` and hand it to :class:`WritePool`; worker threads encode (raw, or
JPEG through ``cv2.imencode``, which releases the GIL) and commit through the storage
writer, then give the buffer back. The bound is the pool: a camera whose buffers are all
in flight has its next frame dropped *with a gap record* (never a wait in the grab
thread). Gap records ride the same queue and need no buffer.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from acquisition.storage import (
    CameraWriter,
    Commit,
    FrameMeta,
    GapKind,
    RecordingFull,
    VolumeFull,
    WriterClosed,
)
from acquisition.storage.writer import page_aligned_empty

log = logging.getLogger(__name__)

LATENCY_WINDOW = 4096  # the newest commits the latency percentiles are taken over


class BufferPool:
    """``count`` page-aligned buffers of one frame shape (O_DIRECT writes them without a copy)."""

    def __init__(self, shape: tuple[int, ...], count: int) -> None:
        if not isinstance(count, int) or count < 2:
            raise ValueError(f"buffer pool count must be an integer >= 2, got {count!r}")
        self.shape = tuple(shape)
        self.count = count
        self._free: deque[np.ndarray] = deque(page_aligned_empty(self.shape) for _ in range(count))
        self._lock = threading.Lock()

    def take(self) -> np.ndarray | None:
        """A free buffer, or None when every buffer is in flight (the caller drops the frame)."""
        with self._lock:
            return self._free.popleft() if self._free else None

    def give(self, buffer: np.ndarray) -> None:
        with self._lock:
            self._free.append(buffer)

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self.count - len(self._free)


@dataclass
class FrameJob:
    meta: FrameMeta
    buffer: np.ndarray
    pool: BufferPool


@dataclass
class GapJob:
    camera: str
    trigger_index: int
    kind: GapKind
    host_receive_ns: int


class WriteStats:
    """Per-camera counters of the pool (written by workers, read by telemetry)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.committed = 0
        self.gaps_written = 0
        self.unrecorded = 0  # frames the writer refused (volume full, recording stopped)
        self.write_errors = 0
        self.bytes_written = 0
        self.latency_ns: deque[int] = deque(maxlen=LATENCY_WINDOW)  # host receive -> committed
        self.stopped: str | None = None  # why the writer stopped taking frames

    def latency_percentiles_ms(self) -> tuple[float | None, float | None]:
        with self.lock:
            values = np.fromiter(self.latency_ns, np.int64)
        if not values.size:
            return None, None
        p50, p99 = np.percentile(values, [50, 99]) / 1e6
        return float(p50), float(p99)


class WritePool:
    """``threads`` workers committing jobs to each camera's writer, in any order."""

    def __init__(self, writers: dict[str, CameraWriter], *, threads: int,
                 on_stopped: Callable[[str, str], None] | None = None,
                 now_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"write pool threads must be an integer >= 1, got {threads!r}")
        self._writers = writers
        self._on_stopped = on_stopped
        self._now_ns = now_ns
        self.stats = {name: WriteStats() for name in writers}
        self._jobs: queue.SimpleQueue[FrameJob | GapJob | None] = queue.SimpleQueue()
        self._pending = 0
        self._pending_lock = threading.Condition()
        self._workers = [threading.Thread(target=self._work, name=f"write-{i}", daemon=True) for i in range(threads)]
        for worker in self._workers:
            worker.start()

    # --- submitting (grab threads; never blocks) ------------------------------------
    def submit(self, job: FrameJob | GapJob) -> None:
        with self._pending_lock:
            self._pending += 1
        self._jobs.put(job)

    @property
    def depth(self) -> int:
        with self._pending_lock:
            return self._pending

    def drain(self, timeout_s: float) -> bool:
        """Wait until every submitted job is done (True) or the timeout passes."""
        with self._pending_lock:
            return self._pending_lock.wait_for(lambda: self._pending == 0, timeout_s)

    def close(self) -> None:
        for _ in self._workers:
            self._jobs.put(None)
        for worker in self._workers:
            worker.join()

    # --- workers ------------------------------------------------------------------
    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                self._do(job)
            except Exception:  # a worker never dies: the job is counted as an error
                camera = job.meta.camera if isinstance(job, FrameJob) else job.camera
                log.exception("camera %s: writing failed", camera)
                with self.stats[camera].lock:
                    self.stats[camera].write_errors += 1
            finally:
                if isinstance(job, FrameJob):
                    job.pool.give(job.buffer)
                with self._pending_lock:
                    self._pending -= 1
                    if self._pending == 0:
                        self._pending_lock.notify_all()

    def _do(self, job: FrameJob | GapJob) -> None:
        camera = job.meta.camera if isinstance(job, FrameJob) else job.camera
        stats = self.stats[camera]
        if stats.stopped is not None:
            with stats.lock:
                stats.unrecorded += isinstance(job, FrameJob)
            return
        writer = self._writers[camera]
        try:
            if isinstance(job, FrameJob):
                commit: Commit = writer.write_frame(job.meta, job.buffer)
            else:
                commit = writer.write_gap(job.trigger_index, job.kind, job.host_receive_ns)
        except (RecordingFull, VolumeFull, WriterClosed, OSError) as exc:
            first = stats.stopped is None
            with stats.lock:
                stats.stopped = str(exc)
                stats.unrecorded += isinstance(job, FrameJob)
            if first and self._on_stopped is not None:
                self._on_stopped(camera, str(exc))
            return
        with stats.lock:
            if isinstance(job, FrameJob):
                stats.committed += 1
                stats.bytes_written += commit.length
                stats.latency_ns.append(commit.committed_ns - job.meta.host_receive_ns)
            else:
                stats.gaps_written += 1
