"""One host's recording pipeline: its cameras, their grab threads, the write pool, the ring.

```python
recorder = HostRecorder(rig, "local1", backend, folder, pulses=bus)   # opens + configures
recorder.arm()            # every camera streams, waiting for its first pulse
...                       # recorder.status(), recorder.take_sync_records()
recorder.stop()           # stop grabbing, close the tail gaps, drain the writers
recorder.close()
```

Restarted on a session folder that exists (after ``kill -9``), it reopens the ring
(storage's recovery runs), reads the pulse timeline it saved, and files new frames from
the first index after the newest one on the volume; the indices in between are
``down`` gaps. Every gap record (with its evidence and reason) is also appended to
``gaps.jsonl`` in the session folder, one JSON object a line.
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from acquisition.cameras.protocol import CameraBackend, CameraError, CameraHealth
from acquisition.livetap import LiveTapWriter
from acquisition.local_server.camera_grabber import CameraGrabber, GrabState
from acquisition.local_server.host_timeline import HostTimeline
from acquisition.local_server.latency import receive_latency_ns
from acquisition.local_server.pulse_timeline import PulseTimeline
from acquisition.local_server.sync_records import AlarmKind, Gap, SyncAlarm
from acquisition.local_server.write_pool import BufferPool, WritePool
from acquisition.rig_model import RigFile
from acquisition.storage import FrameMeta, RingConfig, SessionWriter
from acquisition.storage.session_folder import write_json_atomically
from acquisition.storage.writer import expected_shape
from trigger.observe import EventSource, Listeners, Pulse

log = logging.getLogger(__name__)

TIMELINE_FILE = "local_server.json"
GAPS_FILE = "gaps.jsonl"
SYNC_BACKLOG = 100_000  # filed-frame records waiting for the global server (~5 min of 11 cameras)
ALARM_HISTORY = 256


@dataclass(frozen=True)
class CameraStatus:
    """One camera's figures, as telemetry sends them."""

    camera: str
    state: str  # GrabState value; "stopped_full" when the writer refuses frames
    frames: int  # filed
    committed: int
    dropped: int
    lost: int  # frames the transport lost (the assigner's count)
    gaps: int  # gap records (runs)
    late: int
    reconnects: int
    last_trigger_index: int | None
    queue_depth: int  # frames held or waiting for the writer
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    drift_ppm: float | None
    lag_ns: int | None
    bytes_written: int
    health: CameraHealth | None
    writer_error: str | None


@dataclass(frozen=True)
class SyncEntry:
    camera: str
    trigger_index: int
    frame_id: int
    host_time_ns: int
    device_time_ns: int | None
    exposure_ns: int | None  # clock-corrected exposure on the host clock (Assignment.exposure_ns)


class HostRecorder:
    def __init__(
        self,
        rig: RigFile,
        host: str,
        backend: CameraBackend,
        folder: str | os.PathLike[str],
        *,
        pulses: EventSource[Pulse] | None = None,
        ring: RingConfig | None = None,
        live_tap_prefix: str | None = None,
        live_tap_directory: str = "/dev/shm",
        buffers_per_camera: int = 24,
        write_threads: int | None = None,
        queue_alarm_fraction: float = 0.75,
        reconnect_interval_s: float = 0.5,
        session_id: uuid.UUID | None = None,
        manifest: dict[str, Any] | None = None,
        now_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        cameras = rig.cameras_on(host)
        if not cameras:
            names = ", ".join(repr(h.name) for h in rig.hosts)
            raise ValueError(f"{rig.path}: host {host!r} runs no camera (hosts: {names})")
        if not 0 < queue_alarm_fraction <= 1:
            raise ValueError(f"queue_alarm_fraction must be within (0, 1], got {queue_alarm_fraction!r}")
        self.rig = rig
        self.host = host
        self.folder = pathlib.Path(folder)
        self._backend = backend
        self._now_ns = now_ns
        self._queue_alarm = max(1, int(queue_alarm_fraction * buffers_per_camera))
        self._alarm_active: set[str] = set()
        self.alarms: Listeners[str] = Listeners(f"local server {host} alarms")
        self._recent_alarms: deque[str] = deque(maxlen=ALARM_HISTORY)
        self._sync_lock = threading.Lock()
        self._sync_entries: deque[SyncEntry] = deque(maxlen=SYNC_BACKLOG)
        self._sync_gaps: deque[tuple[Gap, str]] = deque(maxlen=SYNC_BACKLOG)
        self._gaps_lock = threading.Lock()
        self.state = "configured"
        self.ring_config = ring or RingConfig(
            mode=rig.storage.mode, encoding=rig.storage.encoding, jpeg_quality=rig.storage.jpeg_quality
        )
        period_ns = 1e9 / rig.trigger.config.rate_hz
        self.resumed = (self.folder / "manifest.json").exists()
        if self.resumed:
            self.session = SessionWriter.open(self.folder, self.ring_config)
            missing = sorted({c.name for c in cameras} - set(self.session.writers))
            if missing:
                self.session.close()
                raise ValueError(f"{self.folder}: the session on the volume has no camera {missing[0]!r}")
        else:
            self.session = SessionWriter.create(
                self.folder, [c.name for c in cameras], self.ring_config, session_id=session_id,
                manifest={"host": host, **(manifest or {})},
            )
        self.session_id = self.session.session_id
        self.timeline = HostTimeline(period_ns, pulses)
        self._timeline_saved = False
        self._timeline_file_lock = threading.Lock()
        if self.resumed and pulses is None:
            self._restore_timeline()
        self._gaps_file = open(self.folder / GAPS_FILE, "a", encoding="utf-8")  # noqa: SIM115 (lives with the recorder)
        threads = write_threads or max(2, min(8, os.cpu_count() or 2))
        self.pool = WritePool({c.name: self.session.camera(c.name) for c in cameras}, threads=threads,
                              on_stopped=self._writer_stopped, now_ns=now_ns)
        self.grabbers: dict[str, CameraGrabber] = {}
        self._taps: list[LiveTapWriter] = []
        try:
            for rig_camera in cameras:
                settings = rig_camera.settings
                shape = expected_shape(settings.pixel_format.value, settings.width, settings.height)
                tap = None
                if live_tap_prefix is not None:
                    size = 1
                    for n in shape:
                        size *= n
                    tap = LiveTapWriter(live_tap_prefix, rig_camera.name, slot_bytes=size,
                                        directory=live_tap_directory)
                    self._taps.append(tap)
                camera = self._open_camera(rig_camera)
                floor = self._resume_floor(rig_camera.name)
                self.grabbers[rig_camera.name] = CameraGrabber(
                    rig_camera, camera, backend, self.timeline, self.pool,
                    BufferPool(shape, buffers_per_camera), sync=rig.sync,
                    receive_latency_ns=receive_latency_ns(settings, rig.sync),
                    on_gap=self._record_gap, on_alarm=self._alarm, on_filed=self._filed, tap=tap,
                    reconnect_interval_s=reconnect_interval_s, resume_floor=floor, now_ns=now_ns,
                )
        except BaseException:
            self.close()
            raise

    # --- setup ------------------------------------------------------------------------
    def _open_camera(self, rig_camera):
        try:
            camera = self._backend.open(rig_camera.serial)
        except CameraError as exc:
            raise CameraError(f"camera {rig_camera.name}: cannot open {rig_camera.serial!r}: {exc}") from exc
        try:
            camera.configure(rig_camera.settings)
        except CameraError as exc:
            camera.close()
            raise CameraError(f"camera {rig_camera.name}: configuration refused: {exc}") from exc
        return camera

    def _resume_floor(self, camera: str) -> int:
        newest = self.session.camera(camera).status().newest_trigger
        return 0 if newest is None else newest + 1

    def _restore_timeline(self) -> None:
        path = self.folder / TIMELINE_FILE
        try:
            saved = json.loads(path.read_text())
            first, period, boot = int(saved["first_edge_ns"]), float(saved["period_ns"]), saved["boot_id"]
        except FileNotFoundError:
            return  # it crashed before its first frame: the timeline starts afresh
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: unreadable pulse timeline ({exc}); move the file away to start afresh") from exc
        if boot != _boot_id():
            raise ValueError(f"{path}: the pulse timeline was saved before a reboot (boot {boot}); the monotonic "
                             "clock restarted, so this session cannot be resumed: start a new session")
        self.timeline.restore(PulseTimeline(first, period))
        self._timeline_saved = True

    def _save_timeline(self, again: bool = False) -> None:
        """Once (the grab threads call it on every frame filed), or ``again`` after a correction."""
        if self._timeline_saved and not again:
            return
        with self._timeline_file_lock:  # one writer at a time: they share the temporary file
            timeline = self.timeline.timeline
            if timeline is None or (self._timeline_saved and not again):
                return
            self._timeline_saved = True
            write_json_atomically(self.folder / TIMELINE_FILE, {
                "first_edge_ns": timeline.first_edge_ns, "period_ns": timeline.period_ns,
                "clock": "CLOCK_MONOTONIC", "boot_id": _boot_id(),
            })

    # --- verbs ------------------------------------------------------------------------
    def arm(self) -> None:
        """Start every camera streaming: each waits for its first pulse."""
        for grabber in self.grabbers.values():
            grabber.start()
        self.state = "recording"

    def stop(self, pulses_emitted: int | None = None, drain_timeout_s: float = 30.0) -> bool:
        """Stop grabbing, close every camera's tail as a gap (``pulses_emitted``, else the
        pulses the host heard or its timeline counted), and drain the writers; False if
        the writers did not drain in time."""
        if pulses_emitted is None:
            pulses_emitted = self.timeline.pulses_emitted(self._now_ns())
        for grabber in self.grabbers.values():
            grabber.stop(pulses_emitted)
        drained = self.pool.drain(drain_timeout_s)
        self.state = "stopped"
        for name, writer in self.session.writers.items():
            try:
                writer.sync()
            except OSError as exc:
                self._alarm(f"camera {name}: final sync failed: {exc}")
        return drained

    def close(self) -> None:
        for grabber in getattr(self, "grabbers", {}).values():
            if grabber.state in (GrabState.STREAMING, GrabState.RECONNECTING):
                grabber.stop(None)
            grabber.close()
        if hasattr(self, "pool"):
            self.pool.drain(30.0)
            self.pool.close()
        for tap in getattr(self, "_taps", []):
            tap.close()
        if hasattr(self, "timeline"):
            self.timeline.close()
        if hasattr(self, "_gaps_file"):
            with self._gaps_lock:
                self._gaps_file.close()
        self.session.close()
        self.state = "closed"

    # --- callbacks from the grabbers and the pool -------------------------------------
    def _filed(self, camera: str, index: int, meta: FrameMeta, exposure_ns: int | None) -> None:
        self._save_timeline()
        with self._sync_lock:
            self._sync_entries.append(SyncEntry(camera, index, meta.device_frame_id or 0, meta.host_receive_ns,
                                                meta.device_timestamp_ns, exposure_ns))
        depth = self.grabbers[camera]._buffers.in_flight if camera in self.grabbers else 0
        if depth >= self._queue_alarm and camera not in self._alarm_active:
            self._alarm_active.add(camera)
            self._alarm(f"camera {camera}: {depth} frames wait for the writer (alarm at {self._queue_alarm}); "
                        "the volume or the encoder is not keeping up")
        elif depth < self._queue_alarm // 2:
            self._alarm_active.discard(camera)

    def _record_gap(self, gap: Gap, reason: str) -> None:
        with self._sync_lock:
            self._sync_gaps.append((gap, reason))
        line = json.dumps({**gap.to_dict(), "reason": reason, "recorded_ns": self._now_ns()})
        with self._gaps_lock:
            try:
                if not self._gaps_file.closed:
                    self._gaps_file.write(line + "\n")
                    self._gaps_file.flush()
            except OSError as exc:
                log.error("%s: gap record not appended: %s", self.folder / GAPS_FILE, exc)

    def _writer_stopped(self, camera: str, why: str) -> None:
        self._alarm(f"camera {camera}: recording stopped: {why}")

    def _alarm(self, alarm: SyncAlarm | str) -> None:
        text = alarm if isinstance(alarm, str) else alarm.message
        log.warning("%s", text)
        self._recent_alarms.append(text)
        self.alarms.emit(text)

    def note_trigger_count(self, count: int, asked_ns: int, answered_ns: int) -> int:
        """The counting trigger box's pulse count (asked and answered at these host times):
        fed to the host timeline, which follows it; a disagreement is a ``pulse_count`` alarm.
        Returns the disagreement in pulses (0: agreed)."""
        disagreement = self.timeline.note_count(count, asked_ns, answered_ns)
        if disagreement:
            counted = count + disagreement
            self._alarm(SyncAlarm(
                AlarmKind.PULSE_COUNT, None, count, float(counted), float(count),
                f"host {self.host}: the trigger box counted {count} pulses, the host's pulse timeline {counted}; "
                f"the timeline was moved by {disagreement:+d} periods to the box's count (frames filed before "
                "this keep their indices: check the session's gaps around it)",
            ))
            self._save_timeline(again=True)  # the corrected timeline is the one a resume reads
        return disagreement

    # --- snapshots --------------------------------------------------------------------
    def recent_alarms(self) -> list[str]:
        return list(self._recent_alarms)

    def take_sync_records(self) -> tuple[list[SyncEntry], list[tuple[Gap, str]]]:
        """The frames filed and the gaps made since the last call (for ``sync_records``)."""
        with self._sync_lock:
            entries, gaps = list(self._sync_entries), list(self._sync_gaps)
            self._sync_entries.clear()
            self._sync_gaps.clear()
        return entries, gaps

    def status(self) -> list[CameraStatus]:
        out = []
        for name, grabber in self.grabbers.items():
            counts = grabber.counts()
            stats = self.pool.stats[name]
            p50, p99 = stats.latency_percentiles_ms()
            snap = grabber.assigner.snapshot() if grabber.assigner is not None else None
            with stats.lock:
                committed, written, stopped = stats.committed, stats.bytes_written, stats.stopped
            state = "stopped_full" if stopped is not None else grabber.state.value
            out.append(CameraStatus(
                name, state, counts.filed, committed, counts.dropped, snap.frames_lost if snap else 0,
                counts.gaps, counts.late, counts.reconnects, counts.last_trigger_index,
                grabber._buffers.in_flight, p50, p99, snap.drift_ppm if snap else None,
                None if snap is None or snap.lag_ns is None else int(snap.lag_ns), written,
                grabber.health(), stopped,
            ))
        return out


def _boot_id() -> str:
    try:
        return pathlib.Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return "unknown"
