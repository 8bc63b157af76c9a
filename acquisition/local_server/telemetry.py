"""What the daemon sends the global server about its recording: ``telemetry`` (per camera
and per host, every second) and the ``sync_records`` batches (every 0.1 s)."""

from __future__ import annotations

import time

import psutil

from acquisition.local_server.host_recorder import HostRecorder
from global_server.protocol.messages import (
    CameraTelemetry,
    GapRecord,
    SyncRecord,
    SyncRecords,
    Telemetry,
)

SYNC_RECORDS_BATCH = 5000  # records a message: keeps it far under the 4 MiB limit


class TelemetryBuilder:
    """Rates need the previous reading: the frames per camera, the bytes written."""

    def __init__(self, host: str, volume, clock_state: str) -> None:
        self.host, self.volume, self.clock_state = host, volume, clock_state
        self._previous_frames: dict[str, int] = {}
        self._last_bytes = 0
        self._last_ns = 0

    def cameras(self, recorder: HostRecorder | None, interval_s: float) -> list[CameraTelemetry]:
        if recorder is None:
            return []
        out = []
        previous, now = self._previous_frames, {}
        for s in recorder.status():
            now[s.camera] = s.frames
            h = s.health
            health = "none" if h is None else (
                f"{'lost' if h.lost else 'streaming' if h.streaming else 'idle'} delivered={h.frames_delivered} "
                f"lost={h.frames_lost} incomplete={h.frames_incomplete} resends={h.packet_resends} "
                f"temp={h.temperature_c} link={h.link_speed_mbps}")
            fps = max(0, s.frames - previous.get(s.camera, s.frames)) / interval_s
            out.append(CameraTelemetry(s.camera, s.frames, fps, s.lost + s.dropped, s.gaps, s.last_trigger_index,
                                       s.queue_depth, f"{s.state}; {health}", s.drift_ppm, s.lag_ns))
        self._previous_frames = now
        return out

    def telemetry(self, recorder: HostRecorder | None, session: str | None, state: str,
                  interval_s: float) -> Telemetry:
        written = sum(s.bytes_written for s in recorder.status()) if recorder else 0
        now = time.monotonic_ns()
        mb_s = 0.0
        if self._last_ns and written >= self._last_bytes:
            mb_s = (written - self._last_bytes) / 1e6 / ((now - self._last_ns) / 1e9)
        self._last_bytes, self._last_ns = written, now
        usage = psutil.disk_usage(str(self.volume))
        alarms = recorder.recent_alarms()[-16:] if recorder else []
        return Telemetry(self.host, now, session, state, self.cameras(recorder, interval_s), mb_s,
                         usage.percent / 100, psutil.cpu_percent(None), psutil.virtual_memory().percent,
                         self.clock_state, alarms)


def sync_record_batches(host: str, session: str, recorder: HostRecorder) -> list[SyncRecords]:
    """The frames filed and the gaps closed since the last call, as messages (none where
    there are none)."""
    entries, gaps = recorder.take_sync_records()
    if not entries and not gaps:
        return []
    records = [SyncRecord(e.camera, e.trigger_index, e.frame_id, e.host_time_ns, e.device_time_ns, e.exposure_ns)
               for e in entries]
    gap_records = [GapRecord(g.camera, gap_kind(g, reason), g.first_index, g.last_index, reason)
                   for g, reason in gaps]
    return [SyncRecords(host, session, records[i:i + SYNC_RECORDS_BATCH], gap_records if i == 0 else [])
            for i in range(0, max(len(records), 1), SYNC_RECORDS_BATCH)]


def gap_kind(gap, reason: str) -> str:
    """A gap's kind on the wire (``GapRecord.kind``)."""
    if reason.startswith("down"):
        return "down"
    if reason.startswith("dropped"):
        return "dropped"
    return {"mixed": "transport_loss", "undelivered": "transport_loss"}.get(gap.kind.value, gap.kind.value)
