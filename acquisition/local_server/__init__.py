"""The local-server daemon's pure cores: trigger-index assignment, its clock fit and the
gap and alarm records it writes (the daemon itself wires them to cameras and storage)."""

from acquisition.local_server.clock_fit import DeviceClockFit
from acquisition.local_server.latency import receive_latency_ns
from acquisition.local_server.pulse_timeline import PulseTimeline
from acquisition.local_server.sync_records import AlarmKind, Gap, GapKind, SyncAlarm
from acquisition.local_server.trigger_index import (
    AssignerSnapshot,
    Assignment,
    Basis,
    Decision,
    TriggerIndexAssigner,
)

__all__ = [
    "AlarmKind",
    "AssignerSnapshot",
    "Assignment",
    "Basis",
    "Decision",
    "DeviceClockFit",
    "Gap",
    "GapKind",
    "PulseTimeline",
    "SyncAlarm",
    "TriggerIndexAssigner",
    "receive_latency_ns",
]
