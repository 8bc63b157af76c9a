"""One camera's grab thread: take each buffer, file it under its trigger index, hand it on.

The thread only fetches, assigns (the assigner is cheap and not thread-safe: one per
camera, called here), publishes the raw frame to the live tap, copies it into a pool
buffer and submits it; it never waits on storage. A frame that finds no free buffer is
dropped with a ``dropped`` gap record. Frames of a young segment (the first
``reorder_window`` after an anchor; ``confirm_frames - 1`` on the frame-id basis) are
held back so that the assigner's refiles (``Assignment.refiled``) move them before
they are committed. A camera that is lost is closed, reopened, reconfigured, restarted
and re-anchored; the interval in between is the assigner's ``disconnected`` gap.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from acquisition.cameras.protocol import (
    Camera,
    CameraBackend,
    CameraError,
    CameraHealth,
    DeviceLost,
    FetchTimeout,
)
from acquisition.livetap import LiveTapWriter
from acquisition.local_server.host_timeline import HostTimeline
from acquisition.local_server.sync_records import Gap, GapKind, SyncAlarm
from acquisition.local_server.trigger_index import Basis, Decision, TriggerIndexAssigner
from acquisition.local_server.write_pool import BufferPool, FrameJob, GapJob, WritePool
from acquisition.rig_model import RigCamera, SyncSettings
from acquisition.storage import FrameMeta
from acquisition.storage import GapKind as StoredGapKind
from acquisition.storage.writer import stored_stride

log = logging.getLogger(__name__)

FETCH_TIMEOUT_S = 0.2  # how often a waiting grab thread looks at its stop flag


class GrabState(enum.Enum):
    IDLE = "idle"
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    STOPPED = "stopped"


@dataclass
class _Held:
    index: int
    meta: FrameMeta | None  # None: dropped (no buffer)
    job: FrameJob | None
    exposure_ns: int | None = None  # the assigner's clock-corrected exposure (sync health's skew)


@dataclass(frozen=True)
class GrabCounts:
    frames: int  # frames fetched
    filed: int
    dropped: int  # filed, but no buffer free: a ``dropped`` gap
    late: int
    duplicates: int
    unassignable: int
    reconnects: int
    last_trigger_index: int | None
    gaps: int  # gap records (runs) this camera made
    held: int


def stored_gap_kind(kind: GapKind) -> StoredGapKind:
    """The ring's per-index gap kind: only ``missed_pulse`` means no exposure at all."""
    return StoredGapKind.MISSED_PULSE if kind is GapKind.MISSED_PULSE else StoredGapKind.TRANSPORT_LOSS


class CameraGrabber:
    def __init__(
        self,
        rig_camera: RigCamera,
        camera: Camera,
        backend: CameraBackend,
        timeline: HostTimeline,
        pool: WritePool,
        buffers: BufferPool,
        *,
        sync: SyncSettings,
        receive_latency_ns: int,
        on_gap: Callable[[Gap, str], None],
        on_alarm: Callable[[SyncAlarm | str], None],
        on_filed: Callable[[str, int, FrameMeta, int | None], None] | None = None,
        tap: LiveTapWriter | None = None,
        reconnect_interval_s: float = 0.5,
        resume_floor: int = 0,
        now_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.rig_camera = rig_camera
        self.name = rig_camera.name
        self.camera: Camera | None = camera
        self._backend = backend
        self._timeline = timeline
        self._pool = pool
        self._buffers = buffers
        self._sync = sync
        self._latency_ns = receive_latency_ns
        self._on_gap = on_gap
        self._on_alarm = on_alarm
        self._on_filed = on_filed
        self._tap = tap
        self._reconnect_s = reconnect_interval_s
        # after a restart: indices below it are on the volume already (frames or gaps)
        self._floor = resume_floor
        self._now_ns = now_ns
        self.assigner: TriggerIndexAssigner | None = None
        self.state = GrabState.IDLE
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._held: deque[_Held] = deque()
        self._segment_filed = 0
        self._basis: Basis | None = None
        self._frames = self._filed = self._dropped = self._late = self._duplicates = 0
        self._unassignable = self._reconnects = self._gaps = 0
        self._last_index: int | None = None
        self._last_health: CameraHealth | None = None
        self._lock = threading.Lock()  # counters and held frames vs. telemetry readers

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        """Start streaming (the camera is configured) and the grab thread."""
        assert self.camera is not None
        self.camera.start()
        self.state = GrabState.STREAMING
        self._thread = threading.Thread(target=self._run, name=f"grab-{self.name}", daemon=True)
        self._thread.start()

    def stop(self, pulses_emitted: int | None) -> None:
        """Stop grabbing; with ``pulses_emitted``, close the tail after the last frame as a gap."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.camera is not None:
            try:
                self._last_health = self.camera.health()
                self.camera.stop()
            except CameraError as exc:
                log.warning("camera %s: stop failed: %s", self.name, exc)
        with self._lock:
            self._release_held(keep=0)
            if self.assigner is not None and pulses_emitted is not None:
                for gap in self.assigner.finish(pulses_emitted):
                    self._gap(gap, "")
        self.state = GrabState.STOPPED

    def close(self) -> None:
        if self.camera is not None:
            try:
                self.camera.close()
            except CameraError as exc:
                log.warning("camera %s: close failed: %s", self.name, exc)
            self.camera = None

    # --- the grab loop --------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            camera = self.camera
            if camera is None:
                self._reconnect()
                continue
            try:
                frame = camera.fetch(FETCH_TIMEOUT_S)
            except FetchTimeout:
                continue
            except DeviceLost as exc:
                self._lost(str(exc))
                continue
            except CameraError as exc:
                if self._stop.is_set():
                    break
                self._lost(f"fetch failed: {exc}")
                continue
            with frame:
                self._take(frame)

    def _take(self, frame) -> None:
        settings = self.rig_camera.settings
        recv = frame.host_receive_ns
        with self._lock:
            self._frames += 1
            if self.assigner is None:
                timeline = self._timeline.for_frame(recv, self._latency_ns)
                if timeline is None:
                    self._unassignable += 1
                    self._on_alarm(f"camera {self.name}: frame {frame.frame_id} arrived before any pulse was heard; not filed")
                    return
                self.assigner = TriggerIndexAssigner(
                    self.name, timeline, receive_latency_ns=self._latency_ns,
                    reorder_window=self._sync.reorder_window_pulses,
                )
            a = self.assigner.assign(frame.frame_id, frame.device_timestamp_ns, recv)
            for gap in a.gaps:
                self._gap(gap, "")
            for alarm in a.alarms:
                self._on_alarm(alarm)
            if a.refiled:
                self._refile(dict(a.refiled))
            if a.decision is Decision.DUPLICATE:
                self._duplicates += 1
                return
            if a.decision is Decision.LATE:
                self._late += 1  # its index is already a gap record; the record stands
                return
            if a.decision is Decision.UNASSIGNABLE:
                self._unassignable += 1
                return
            index = a.index
            assert index is not None
            if index < self._floor:
                self._late += 1  # filed before the restart, or a gap record stands there
                return
            self._filed += 1
            self._segment_filed += 1
            self._basis = a.basis
            self._last_index = index if self._last_index is None else max(self._last_index, index)
            pixel_format = frame.pixel_format.value
            meta = FrameMeta(
                self.name, index, frame.frame_id, frame.device_timestamp_ns, recv,
                settings.width, settings.height, pixel_format,
                stored_stride(pixel_format, settings.width), frame.status.value,
            )
            pixels = frame.pixels
            if self._tap is not None:
                self._tap.publish(index, pixels, pixel_format=pixel_format, width=settings.width,
                                  height=settings.height, stride=meta.stride, device_frame_id=frame.frame_id,
                                  device_timestamp_ns=frame.device_timestamp_ns, host_receive_ns=recv)
            buffer = self._buffers.take()
            job = None
            if buffer is not None:
                # The copy out of the driver's buffer, straight from its strides: flattening a
                # strided frame (a sim camera's view, a padded row) first would add a temporary.
                np.copyto(buffer.reshape(-1)[: pixels.size].reshape(pixels.shape), pixels)
                job = FrameJob(meta, buffer, self._buffers)
            self._held.append(_Held(index, meta if job is not None else None, job, a.exposure_ns))
            self._release_held(keep=self._hold_limit())

    def _hold_limit(self) -> int:
        if self._segment_filed < self._sync.reorder_window_pulses:
            return self._sync.reorder_window_pulses
        return 2 if self._basis is Basis.FRAME_ID else 0  # confirm_frames - 1 of the assigner

    def _refile(self, moves: dict[int, int]) -> None:
        moved = set()
        for held in self._held:
            if held.index in moves:
                new = moves[held.index]
                moved.add(held.index)
                if held.exposure_ns is not None:  # the same shutter time, one grid step over
                    held.exposure_ns += round((new - held.index) * self._timeline.period_ns)
                held.index = new
                if held.job is not None:
                    held.job.meta = replace(held.job.meta, trigger_index=new)
        missing = sorted(set(moves) - moved)
        if missing:
            self._on_alarm(f"camera {self.name}: frames at trigger indices {missing} were committed before the "
                           "assigner moved them; they stay at their first index")
        self._last_index = max(h.index for h in self._held) if self._held else self._last_index

    def _release_held(self, keep: int) -> None:
        while len(self._held) > keep:
            held = self._held.popleft()
            if held.job is None:
                self._dropped += 1
                gap = Gap(self.name, GapKind.TRANSPORT_LOSS, held.index, held.index, 1, 0, basis="dropped")
                self._on_gap(gap, "dropped: every frame buffer of this camera was waiting for the writer")
                self._pool.submit(GapJob(self.name, held.index, StoredGapKind.TRANSPORT_LOSS, self._now_ns()))
                continue
            self._pool.submit(held.job)
            if self._on_filed is not None:
                self._on_filed(self.name, held.index, held.job.meta, held.exposure_ns)

    def _gap(self, gap: Gap, reason: str) -> None:
        if gap.last_index < self._floor:
            return
        if gap.first_index < self._floor:  # the run since the last index on the volume: the daemon was down
            lost = min(gap.frames_lost, gap.last_index - self._floor + 1)
            gap = replace(gap, first_index=self._floor, frames_lost=lost,
                          pulses_missed=gap.last_index - self._floor + 1 - lost)
            reason = reason or "down: the local server was not running (restarted after a crash or kill)"
        self._gaps += 1
        self._on_gap(gap, reason)
        kind = stored_gap_kind(gap.kind)
        now = self._now_ns()
        for index in range(gap.first_index, gap.last_index + 1):
            self._pool.submit(GapJob(self.name, index, kind, now))

    # --- reconnecting ---------------------------------------------------------------
    def _lost(self, why: str) -> None:
        self._on_alarm(f"camera {self.name} ({self.rig_camera.serial}) lost: {why}; reopening")
        with self._lock:
            self._release_held(keep=0)
            if self.assigner is not None:
                for gap in self.assigner.reanchor():
                    self._gap(gap, "")
            self._segment_filed = 0
        camera, self.camera = self.camera, None
        if camera is not None:
            with contextlib.suppress(CameraError):
                self._last_health = camera.health()
            try:
                camera.close()
            except CameraError as exc:
                log.debug("camera %s: close after loss: %s", self.name, exc)
        self.state = GrabState.RECONNECTING

    def _reconnect(self) -> None:
        if self._stop.wait(self._reconnect_s):
            return
        try:
            camera = self._backend.open(self.rig_camera.serial)
        except CameraError:
            return
        try:
            camera.configure(self.rig_camera.settings)
            camera.start()
        except CameraError as exc:
            log.info("camera %s: reopened but not restarted yet: %s", self.name, exc)
            with contextlib.suppress(CameraError):
                camera.close()
            return
        with self._lock:
            self._reconnects += 1
        self.camera = camera
        self.state = GrabState.STREAMING
        self._on_alarm(f"camera {self.name} ({self.rig_camera.serial}) reopened, re-armed and re-anchoring")

    # --- snapshots ------------------------------------------------------------------
    def counts(self) -> GrabCounts:
        with self._lock:
            return GrabCounts(self._frames, self._filed, self._dropped, self._late, self._duplicates,
                              self._unassignable, self._reconnects, self._last_index, self._gaps, len(self._held))

    def health(self) -> CameraHealth | None:
        camera = self.camera
        if camera is None:
            return self._last_health
        try:
            return camera.health()
        except CameraError:
            return self._last_health
