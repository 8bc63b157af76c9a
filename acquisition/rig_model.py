"""The typed contents of a rig file: what :func:`acquisition.rigfile.load_rig_file` returns.

Frozen dataclasses and enums, with two small helpers (``resolve_cti``, ``backend_counts``);
parsing and validation live in ``acquisition.rigfile``.
"""

from __future__ import annotations

import enum
import os
import pathlib
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from acquisition.cameras.protocol import CameraSettings
from acquisition.config_schema import ConfigError
from trigger.protocol import TriggerConfig

GENTL_PATH_VARIABLE = "GENICAM_GENTL64_PATH"


class CameraBackendKind(enum.Enum):
    HARVESTERS = "harvesters"  # any GenTL producer (.cti)
    ARAVIS = "aravis"  # GigE Vision / USB3 Vision through Aravis
    SIM = "sim"  # the simulated studio


class TriggerDevice(enum.Enum):
    AGILENT_33120A = "agilent33120a"  # SCPI over RS-232
    TRIGGERBOX = "triggerbox"  # the microcontroller box (serial)
    SIM = "sim"  # the simulated trigger bus


class SimSource(enum.Enum):
    """What a ``sim`` camera shows."""

    PATTERN = "pattern"  # the cheap test pattern made to measure for the pixel format
    RENDER = "render"  # the synthetic macaque scene, rendered from the camera's viewpoint


class StorageMode(enum.Enum):
    RECORD = "record"  # never overwrite a frame that has not been archived
    RING = "ring"  # keep the newest frames, overwrite the oldest


class Encoding(enum.Enum):
    RAW = "raw"
    JPEG = "jpeg"
    LOSSLESS = "lossless"  # row differences + zstd level 1: every bit, ~2.1x smaller than raw


@dataclass(frozen=True)
class RigCamera:
    name: str  # the camera's name in the calibration file
    serial: str  # device serial number or user id, as the backend opens it
    host: str  # the [[host]] whose local server runs it
    backend: CameraBackendKind
    settings: CameraSettings
    cti: pathlib.Path | None = None  # harvesters: GenTL producer; None: the host's GENICAM_GENTL64_PATH
    address: str | None = None  # aravis: the device's IP address, where discovery should not decide
    source: SimSource | None = None  # sim: what it shows (None for other backends)
    scene_seed: int | None = None  # sim: the scene's seed; one seed, one animal in every view
    scene_frames: int | None = None  # sim, render: scene frames rendered ahead at start, then looped


@dataclass(frozen=True)
class RigHost:
    name: str
    address: str  # IP address or host name of its local server
    volume: pathlib.Path | None = None  # this host's ring-buffer folder, where not [storage] volume


@dataclass(frozen=True)
class TriggerSettings:
    device: TriggerDevice
    host: str  # the [[host]] that owns the port
    port: str | None  # serial device or pyserial URL; None only for the sim device
    config: TriggerConfig
    wire: str | None = None  # the simulated TTL wire's endpoint (simulated studios only)


@dataclass(frozen=True)
class StorageSettings:
    volume: pathlib.Path  # ring-buffer folder on each host's NVMe volume
    mode: StorageMode
    encoding: Encoding
    jpeg_quality: int


@dataclass(frozen=True)
class Endpoints:
    control: str  # the global server's control socket
    telemetry: str  # where local servers send telemetry and sync records
    pose_stream: str  # ZeroMQ PUB of the 3D poses


@dataclass(frozen=True)
class SyncSettings:
    """Thresholds of the live sync health and the trigger-index assigner (``[sync]``)."""

    skew_alarm_ms: float = 1.0  # spread of clock-corrected exposures at one trigger index
    stall_timeout_s: float = 2.0  # no frame from a camera for this long while pulses run
    frame_wait_ms: float = 500.0  # after a pulse's edge, how long its frames may take to arrive
    reorder_window_pulses: int = 8  # a run of missing indices is final this far behind the newest
    counter_tolerance_frames: int = 0  # device counter vs pulse count, beyond explained gaps
    gap_report_timeout_s: float = 5.0  # how long a missing frame may wait for its gap record
    receive_latency_ms: float | None = None  # pulse edge to host receive; None: from the exposure

    def __post_init__(self) -> None:
        for key in ("skew_alarm_ms", "stall_timeout_s", "frame_wait_ms", "gap_report_timeout_s"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and value > 0):
                raise ValueError(f"sync setting {key} must be a number > 0, got {value!r}")
        for key, least in (("reorder_window_pulses", 1), ("counter_tolerance_frames", 0)):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"sync setting {key} must be an integer >= {least}, got {value!r}")
        latency = self.receive_latency_ms
        if latency is not None and not (isinstance(latency, int | float) and latency >= 0):
            raise ValueError(f"sync setting receive_latency_ms must be a number >= 0, got {latency!r}")


@dataclass(frozen=True)
class RigFile:
    path: pathlib.Path
    cameras: tuple[RigCamera, ...]  # file order
    hosts: tuple[RigHost, ...]
    trigger: TriggerSettings
    storage: StorageSettings
    endpoints: Endpoints
    calibration: pathlib.Path | None  # resolved against the rig file's folder
    sync: SyncSettings = SyncSettings()  # the optional [sync] table

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> RigCamera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"{self.path}: no camera named {name!r}")

    def cameras_on(self, host: str) -> tuple[RigCamera, ...]:
        return tuple(c for c in self.cameras if c.host == host)

    def volume_of(self, host: str) -> pathlib.Path:
        """The ring-buffer folder of ``host``: its own ``volume``, else ``[storage] volume``."""
        for h in self.hosts:
            if h.name == host:
                return h.volume if h.volume is not None else self.storage.volume
        raise KeyError(f"{self.path}: no host named {host!r}")

    def check_calibration_names(self, calibration_names: Iterable[str], source: str) -> None:
        """Raise ``ConfigError`` unless the rig and the calibration name the same cameras."""
        calibration = list(calibration_names)
        in_calibration, in_rig = set(calibration), set(self.camera_names)
        missing = [n for n in self.camera_names if n not in in_calibration]
        extra = [n for n in calibration if n not in in_rig]
        problems = []
        if missing:
            problems.append(f"not in the calibration: {_some_names(missing)}")
        if extra:
            problems.append(f"not in the rig: {_some_names(extra)}")
        if problems:
            raise ConfigError(f"{self.path}: camera names differ from {source}: {'; '.join(problems)}")


def _some_names(names: list[str], shown: int = 6) -> str:
    """Up to ``shown`` quoted names, then how many there are in all (one-line errors)."""
    text = ", ".join(map(repr, names[:shown]))
    return text if len(names) <= shown else f"{text}, ... ({len(names)} in all)"


def resolve_cti(camera: RigCamera, environ: Mapping[str, str] | None = None) -> pathlib.Path:
    """The GenTL producer of a harvesters camera: its ``cti``, else the first ``.cti`` on
    ``GENICAM_GENTL64_PATH`` (checked on the host that opens the camera, not at load)."""
    if camera.cti is not None:
        return camera.cti
    environ = os.environ if environ is None else environ
    folders = [f for f in environ.get(GENTL_PATH_VARIABLE, "").split(os.pathsep) if f]
    for folder in folders:
        found = sorted(pathlib.Path(folder).glob("*.cti"))
        if found:
            return found[0]
    raise ConfigError(
        f"camera {camera.name!r}: no 'cti' in the rig file and no .cti file on "
        f"{GENTL_PATH_VARIABLE}={environ.get(GENTL_PATH_VARIABLE, '')!r}"
    )


def backend_counts(rig: RigFile) -> Counter[CameraBackendKind]:
    """How many cameras use each backend."""
    return Counter(c.backend for c in rig.cameras)
