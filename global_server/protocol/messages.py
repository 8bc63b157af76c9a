"""Every message of the control plane, one frozen dataclass per type (docs/protocol.md).

A message's fields are its dataclass fields, typed with the small vocabulary the codec
checks on receipt: ``str``, ``int``, ``float``, ``bool``, ``bytes``, ``X | None``,
``tuple[X, ...]`` (a msgpack array), ``dict[str, X]`` (a map with string keys), a nested
record dataclass, and ``Any`` (any msgpack value, for free-form metadata). A field with a
default may be left out by the sender. Names carry units (``_ns``, ``_s``, ``_hz``).

Times are nanoseconds: ``*_ns`` on the sender's ``time.monotonic_ns`` unless the name says
``wall`` (``time.time_ns``). Trigger indices are 0-based from the session's arm
(DESIGN.md "trigger index").
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, ClassVar

PROTOCOL_VERSION = "1.0"  # MAJOR.MINOR; docs/protocol.md carries the same number


class ErrorCode(enum.Enum):
    """Why a request failed; the ``code`` of an :class:`Error` reply."""

    MALFORMED = "malformed"  # not msgpack, or not a map with string keys
    OVERSIZE = "oversize"  # longer than the receiver's limit
    UNKNOWN_TYPE = "unknown_type"
    INVALID_FIELD = "invalid_field"  # missing or mistyped field
    VERSION_MISMATCH = "version_mismatch"
    UNSUPPORTED = "unsupported"  # a valid message this receiver has no handler for
    ILLEGAL_STATE = "illegal_state"  # e.g. start before arm; the message names the state
    FAILED = "failed"  # the handler tried and failed; the message says why
    INTERNAL = "internal"  # the handler crashed; the receiver stays up


@dataclass(frozen=True)
class Message:
    """Base of every message type; ``TYPE`` is the ``type`` value on the wire."""

    TYPE: ClassVar[str] = ""


# -- records nested in messages ----------------------------------------------------------


@dataclass(frozen=True)
class PreflightCheck:
    name: str  # e.g. "receive_buffer", "mtu", "free_space", "write_bandwidth", "camera", "clock_sync"
    passed: bool
    detail: str  # what was measured
    fix: str = ""  # what the operator should do, where it failed
    camera: str | None = None  # the camera a per-camera check is about


@dataclass(frozen=True)
class CameraTelemetry:
    camera: str
    frames: int  # frames filed this session
    frames_per_s: float  # over the last telemetry interval
    lost: int  # frames the transport lost
    gaps: int  # gap records written
    last_trigger_index: int | None
    queue_depth: int  # frames waiting for the encoder/writer
    health: str  # the camera's health snapshot, one line
    drift_ppm: float | None = None  # device clock against the host, from the clock fit
    lag_ns: int | None = None  # host receive time minus pulse edge time, last frame


@dataclass(frozen=True)
class SyncRecord:
    """One frame filed under its trigger index (sync health works from these)."""

    camera: str
    trigger_index: int
    frame_id: int
    host_time_ns: int  # host receive time
    device_time_ns: int | None  # the camera's timestamp, None where the device has none
    corrected_time_ns: int | None  # device time through the clock fit, on the host clock


@dataclass(frozen=True)
class GapRecord:
    camera: str
    kind: str  # "missed_pulse", "transport_loss", "disconnected", "down", "dropped"
    first_index: int
    last_index: int  # inclusive
    reason: str = ""


@dataclass(frozen=True)
class CameraReport:
    expected: int
    received: int
    gaps: int


# -- envelope-level messages: registration, heartbeat, replies ---------------------------


@dataclass(frozen=True)
class Register(Message):
    """A local server introduces itself to the global server (first message it sends)."""

    TYPE: ClassVar[str] = "register"
    host: str
    software_version: str
    cameras: tuple[str, ...]  # the names of the cameras it runs
    pid: int
    session: str | None = None  # the session it is recording, when it re-registers


@dataclass(frozen=True)
class Registered(Message):
    TYPE: ClassVar[str] = "registered"
    server_version: str  # the global server's software version
    heartbeat_interval_s: float


@dataclass(frozen=True)
class Heartbeat(Message):
    """Either side, every ``heartbeat_interval_s``; the server answers with one."""

    TYPE: ClassVar[str] = "heartbeat"
    sent_ns: int


@dataclass(frozen=True)
class Ack(Message):
    """A command done; ``state`` is the receiver's state after it."""

    TYPE: ClassVar[str] = "ack"
    state: str
    detail: str = ""


@dataclass(frozen=True)
class Error(Message):
    TYPE: ClassVar[str] = "error"
    code: str  # an ErrorCode value
    message: str  # one line naming the offending value and what was expected


# -- global server -> local server -------------------------------------------------------


@dataclass(frozen=True)
class Configure(Message):
    TYPE: ClassVar[str] = "configure"
    session: str
    rig_toml: str  # the rig file's text
    calibration_toml: str
    metadata: dict[str, Any] = field(default_factory=dict)  # subject, experimenter, ...


@dataclass(frozen=True)
class Preflight(Message):
    TYPE: ClassVar[str] = "preflight"
    session: str
    planned_duration_s: float | None = None  # free space is checked against it


@dataclass(frozen=True)
class PreflightReport(Message):
    TYPE: ClassVar[str] = "preflight_report"
    host: str
    passed: bool
    checks: tuple[PreflightCheck, ...]


@dataclass(frozen=True)
class Arm(Message):
    TYPE: ClassVar[str] = "arm"
    session: str


@dataclass(frozen=True)
class Armed(Message):
    """Every camera of the host waits for its first pulse."""

    TYPE: ClassVar[str] = "armed"
    host: str
    cameras: tuple[str, ...]  # every camera that is armed


@dataclass(frozen=True)
class Start(Message):
    TYPE: ClassVar[str] = "start"
    session: str


@dataclass(frozen=True)
class Stop(Message):
    TYPE: ClassVar[str] = "stop"
    session: str
    last_trigger_index: int | None = None  # drain until every camera delivered it


@dataclass(frozen=True)
class Status(Message):
    TYPE: ClassVar[str] = "status"


@dataclass(frozen=True)
class HostStatus(Message):
    """A local server's answer to ``status``."""

    TYPE: ClassVar[str] = "host_status"
    host: str
    state: str
    session: str | None
    cameras: tuple[CameraTelemetry, ...]
    alarms: tuple[str, ...] = ()


@dataclass(frozen=True)
class Shutdown(Message):
    TYPE: ClassVar[str] = "shutdown"


# -- the trigger generator, on the host that owns its port --------------------------------


@dataclass(frozen=True)
class TriggerArm(Message):
    TYPE: ClassVar[str] = "trigger_arm"
    rate_hz: float
    duty_cycle: float = 0.5


@dataclass(frozen=True)
class TriggerStart(Message):
    TYPE: ClassVar[str] = "trigger_start"
    pulses: int | None = None  # None: free-running


@dataclass(frozen=True)
class TriggerStop(Message):
    TYPE: ClassVar[str] = "trigger_stop"


@dataclass(frozen=True)
class TriggerStatusRequest(Message):
    TYPE: ClassVar[str] = "trigger_status"


@dataclass(frozen=True)
class TriggerStatusReport(Message):
    """``trigger.protocol.TriggerStatus`` on the wire."""

    TYPE: ClassVar[str] = "trigger_status_report"
    state: str
    rate_hz: float | None
    pulses_requested: int | None
    pulses_emitted: int | None  # None where the device does not count
    counts_pulses: bool
    errors: tuple[str, ...] = ()
    detail: str = ""


# -- local server -> global server, unsolicited (no reply) --------------------------------


@dataclass(frozen=True)
class Telemetry(Message):
    """Every second, per host."""

    TYPE: ClassVar[str] = "telemetry"
    host: str
    sent_ns: int
    session: str | None
    state: str
    cameras: tuple[CameraTelemetry, ...]
    disk_write_mb_s: float
    disk_fill: float  # fraction of the volume used, 0..1
    cpu_percent: float
    memory_percent: float
    clock_sync: str  # "synchronised", "unsynchronised" or "unknown", with the source
    alarms: tuple[str, ...] = ()


@dataclass(frozen=True)
class SyncRecords(Message):
    """The frames filed and the gaps written since the last batch, per host."""

    TYPE: ClassVar[str] = "sync_records"
    host: str
    session: str
    records: tuple[SyncRecord, ...]
    gaps: tuple[GapRecord, ...] = ()


# -- operator -> global server ------------------------------------------------------------


@dataclass(frozen=True)
class SessionStart(Message):
    TYPE: ClassVar[str] = "session_start"
    name: str
    duration_s: float | None = None
    pulses: int | None = None
    subject: str = ""
    experimenter: str = ""
    experiment_protocol: str = ""  # the lab's protocol, not this wire protocol
    notes: str = ""


@dataclass(frozen=True)
class SessionStop(Message):
    TYPE: ClassVar[str] = "session_stop"


@dataclass(frozen=True)
class SessionState(Message):
    """The global server's answer to session_start / session_stop."""

    TYPE: ClassVar[str] = "session_state"
    name: str
    state: str  # idle, configured, preflight, armed, recording, draining, finalized, failed, aborted
    detail: str = ""


@dataclass(frozen=True)
class SessionsList(Message):
    TYPE: ClassVar[str] = "sessions_list"


@dataclass(frozen=True)
class Sessions(Message):
    TYPE: ClassVar[str] = "sessions"
    names: tuple[str, ...]


@dataclass(frozen=True)
class SessionReportRequest(Message):
    TYPE: ClassVar[str] = "session_report_request"
    name: str


@dataclass(frozen=True)
class SessionReport(Message):
    TYPE: ClassVar[str] = "session_report"
    name: str
    state: str
    frames_expected: int
    frames_received: int
    gaps: int
    cameras: dict[str, CameraReport]
    folders: dict[str, str]  # host -> session folder on that host
    manifest: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RigStatus(Message):
    """The global server's answer to ``status`` from an operator."""

    TYPE: ClassVar[str] = "rig_status"
    hosts: tuple[HostStatus, ...]
    session: str | None
    state: str
    alarms: tuple[str, ...] = ()


RECORD_TYPES = (PreflightCheck, CameraTelemetry, SyncRecord, GapRecord, CameraReport)

MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Register,
        Registered,
        Heartbeat,
        Ack,
        Error,
        Configure,
        Preflight,
        PreflightReport,
        Arm,
        Armed,
        Start,
        Stop,
        Status,
        HostStatus,
        Shutdown,
        TriggerArm,
        TriggerStart,
        TriggerStop,
        TriggerStatusRequest,
        TriggerStatusReport,
        Telemetry,
        SyncRecords,
        SessionStart,
        SessionStop,
        SessionState,
        SessionsList,
        Sessions,
        SessionReportRequest,
        SessionReport,
        RigStatus,
    )
}

__all__ = [
    "MESSAGE_TYPES",
    "PROTOCOL_VERSION",
    "RECORD_TYPES",
    "ErrorCode",
    "Message",
    *(cls.__name__ for cls in RECORD_TYPES),
    *(cls.__name__ for cls in MESSAGE_TYPES.values()),
]
