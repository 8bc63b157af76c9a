"""What the session controller holds of the one session it runs, and what builds it up.

:class:`SessionRecord` is the session's state machine, the operator's request and what
the hosts' sync records made of it: the pulse timeline and sync health (built from the
first batch), the frame-interval series of the report, and the ``down`` gaps of a host
that was away. The functions here work on that record alone; the controller's lock is
held by the caller wherever the record is shared with the control server's thread.
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from acquisition.local_server.pulse_timeline import PulseTimeline
from acquisition.local_server.sync_records import Gap, GapKind
from acquisition.rig_model import RigFile
from global_server.protocol import messages as m
from global_server.session_state import SessionStateMachine
from global_server.sync_health import SyncHealth

SESSION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
INTERVAL_BIN_S = 1.0  # the report's frame-interval series: one point per camera per second
_WIRE_GAP_KINDS = {
    "missed_pulse": GapKind.MISSED_PULSE, "transport_loss": GapKind.TRANSPORT_LOSS, "mixed": GapKind.MIXED,
    "disconnected": GapKind.DISCONNECTED, "undelivered": GapKind.UNDELIVERED, "down": GapKind.DISCONNECTED,
    "dropped": GapKind.TRANSPORT_LOSS,
}  # fmt: skip


@dataclass
class SessionRecord:
    """The session the controller runs (or ran last): see the module docstring."""

    machine: SessionStateMachine
    request: m.SessionStart
    rate_hz: float
    health: SyncHealth | None = None
    timeline: PulseTimeline | None = None
    started_ns: int | None = None  # the trigger's start
    first_pulse_ns: int | None = None  # the first sync record's pulse edge
    pulses_ended: int | None = None  # the burst is over after this many pulses
    down_gaps: list[m.GapRecord] = field(default_factory=list)
    intervals: dict[str, dict[int, float]] = field(
        default_factory=dict
    )  # camera -> second -> max ms
    last_frame: dict[str, tuple[int, int]] = field(
        default_factory=dict
    )  # camera -> (index, host ns)
    rebuilt: bool = False
    stopping: bool = False


def configure_message(session: SessionRecord, rig_text: str, calibration_text: str) -> m.Configure:
    r = session.request
    metadata = {
        "subject": r.subject, "experimenter": r.experimenter, "protocol": r.experiment_protocol, "notes": r.notes,
        "duration_s": r.duration_s, "pulses": r.pulses,
    }  # fmt: skip
    return m.Configure(session.machine.name, rig_text, calibration_text, metadata)


def feed_sync_records(session: SessionRecord, rig: RigFile, msg: m.SyncRecords) -> None:
    """One host's batch into the session: sync health (made from the first batch), the
    frame-interval series and each camera's newest frame; its gap records into sync health."""
    names = set(rig.camera_names)
    records = [r for r in msg.records if r.camera in names]
    if records and session.health is None:
        first = min(records, key=lambda r: r.trigger_index)
        period = 1e9 / session.rate_hz
        edge = (
            first.corrected_time_ns if first.corrected_time_ns is not None else first.host_time_ns
        )
        session.timeline = PulseTimeline(int(edge - first.trigger_index * period), period)
        session.health = SyncHealth(rig.camera_names, session.timeline, rig.sync)
        if session.pulses_ended is not None:
            session.health.end_pulses(session.pulses_ended)
    if session.first_pulse_ns is None and records:
        session.first_pulse_ns = time.monotonic_ns()
    health = session.health
    if health is None:
        return
    if records:
        health.record_frames(
            [r.camera for r in records],
            [r.trigger_index for r in records],
            [np.nan if r.corrected_time_ns is None else r.corrected_time_ns for r in records],
            [r.host_time_ns for r in records],
            [r.frame_id for r in records],
        )
        bin_pulses = max(1, round(session.rate_hz * INTERVAL_BIN_S))
        for r in records:
            last = session.last_frame.get(r.camera)
            if last is not None and r.trigger_index > last[0]:
                ms = (r.host_time_ns - last[1]) / 1e6 / (r.trigger_index - last[0])
                series = session.intervals.setdefault(r.camera, {})
                b = r.trigger_index // bin_pulses
                series[b] = max(series.get(b, 0.0), ms)
            if last is None or r.trigger_index > last[0]:
                session.last_frame[r.camera] = (r.trigger_index, r.host_time_ns)
    for g in msg.gaps:
        if g.camera in names and g.first_index <= g.last_index:
            kind = _WIRE_GAP_KINDS.get(g.kind, GapKind.UNDELIVERED)
            length = g.last_index - g.first_index + 1
            lost = length if kind is GapKind.TRANSPORT_LOSS else 0
            health.record_gap(Gap(g.camera, kind, g.first_index, g.last_index, lost, length - lost))


def note_drift(session: SessionRecord, msg: m.Telemetry) -> None:
    """The clock drift a host's telemetry reports per camera, into sync health."""
    if session.health is not None:
        for cam in msg.cameras:
            if cam.drift_ppm is not None and cam.camera in session.health.names:
                session.health.note_drift(cam.camera, cam.drift_ppm)


def down_from(session: SessionRecord, timeline: PulseTimeline, cameras: Sequence[str]) -> int:
    """The trigger index a lost host's down time starts at."""
    # its down time starts after the newest frame it filed (the loss is noticed later)
    newest = [session.last_frame[c][0] for c in cameras if c in session.last_frame]
    return max(newest) + 1 if newest else timeline.emitted_by(time.monotonic_ns())


def note_down(
    session: SessionRecord,
    host: str,
    cameras: Sequence[str],
    first: int | None,
    back: int | None,
) -> None:
    """A host that was down from trigger index ``first`` and rejoined at ``back``: a
    ``down`` gap of each of its cameras, for the report."""
    if first is not None and back is not None and back > first:
        for cam in cameras:
            session.down_gaps.append(
                m.GapRecord(cam, "down", first, back - 1, f"host {host} was down")
            )


def drained(session: SessionRecord, alive_cameras: set[str], last: int) -> bool:
    """Every camera of a connected host has trigger index ``last`` (or a gap explains it)."""
    snap = session.health.snapshot() if session.health is not None else None
    if snap is None:
        return True
    return all(
        c.last_index is not None and c.last_index >= last
        for c in snap.cameras
        if c.name in alive_cameras
    )
