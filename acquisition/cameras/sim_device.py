"""The simulated camera as a device: its feature ranges, counters and clock.

``SimDeviceModel`` is what a datasheet says (sensor size, formats, exposure and gain
ranges, readout time, link speed, frame-counter width); ``SimCameraSpec`` is one unit
of it in the studio (serial, user id, its own clock offset and drift, its faults).
``validate_settings`` checks a ``CameraSettings`` against a model the way a GenICam
node map would, naming the camera and the feature it refuses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from acquisition.cameras.frame_source import CHANNELS_OF_FORMAT, FrameSource
from acquisition.cameras.protocol import (
    CameraSettings,
    ConfigurationRefused,
    PixelFormat,
    TriggerMode,
)
from acquisition.cameras.sim_faults import NO_FAULTS, FaultPlan


@dataclass(frozen=True)
class SimDeviceModel:
    """Datasheet of the simulated camera (defaults: a Blackfly S class 1.3 MP GigE camera)."""

    model: str = "SimCam BFS-1.3M"
    vendor: str = "OpenMonkeyStudio"
    sensor_width: int = 1280
    sensor_height: int = 1024
    pixel_formats: tuple[PixelFormat, ...] = (
        PixelFormat.MONO8,
        PixelFormat.BAYER_RG8,
        PixelFormat.RGB8,
    )
    exposure_range_us: tuple[float, float] = (10.0, 30000.0)
    gain_range_db: tuple[float, float] = (0.0, 47.0)
    max_frame_rate_hz: float = 80.0
    readout_us: float = 12_000.0  # sensor readout after the exposure; the camera is busy meanwhile
    transfer_latency_us: float = 2_000.0  # end of exposure to host receive
    link_speed_mbps: float = 1000.0
    counter_bits: int = 16  # GigE Vision block id; 64 for USB3 Vision / GEV 2.0 extended ids
    counter_start: int = 1  # first frame id after open (e.g. 65400 to exercise the wrap)
    max_buffers: int = 1024

    def __post_init__(self) -> None:
        if not 8 <= self.counter_bits <= 64:
            raise ValueError(
                f"sim device counter_bits must be within 8..64, got {self.counter_bits!r}"
            )
        if not 1 <= self.counter_start < (1 << self.counter_bits):
            raise ValueError(
                f"sim device counter_start must be within 1..{(1 << self.counter_bits) - 1}, "
                f"got {self.counter_start!r}"
            )
        for key in ("readout_us", "transfer_latency_us"):
            if getattr(self, key) < 0:
                raise ValueError(f"sim device {key} must be >= 0, got {getattr(self, key)!r}")


def frame_bytes(settings: CameraSettings) -> int:
    return settings.width * settings.height * CHANNELS_OF_FORMAT[settings.pixel_format]


@dataclass(frozen=True)
class SimCameraCounters:
    """What happened inside the device since ``start`` (for tests and benchmarks)."""

    exposures: int = 0
    missed_pulses: int = 0  # pulses with no exposure (injected, or the camera was busy)
    lost_in_transport: int = 0
    lost_no_buffer: int = 0  # arrived while every host buffer was queued or held
    duplicated: int = 0
    incomplete: int = 0
    delivered: int = 0  # entered the host queue


def without_second_half(pixels: np.ndarray) -> np.ndarray:
    """A read-only copy whose rows from the middle on are zero: the payload that never came."""
    partial = pixels.copy()
    partial[pixels.shape[0] // 2 :] = 0
    partial.flags.writeable = False
    return partial


def next_frame_id(frame_id: int, counter_bits: int) -> int:
    """The frame id after ``frame_id``: wraps to 1, never 0 (0 means 'no id' in GigE Vision)."""
    following = frame_id + 1
    return 1 if following >= (1 << counter_bits) else following


@dataclass(frozen=True)
class SimCameraSpec:
    """One simulated camera of the studio."""

    serial: str
    user_id: str
    index: int  # which camera of the frame source it is
    clock_offset_ns: int = 0
    clock_drift_ppm: float = 0.0
    faults: FaultPlan = NO_FAULTS
    model: SimDeviceModel = field(default_factory=SimDeviceModel)

    def device_timestamp_ns(self, true_ns: int) -> int:
        """The device clock at host-monotonic time ``true_ns``: offset + t · (1 + ppm·1e-6)."""
        return self.clock_offset_ns + true_ns + round(true_ns * self.clock_drift_ppm * 1e-6)

    @property
    def label(self) -> str:
        return f"sim camera {self.serial} ({self.user_id})"


def studio_camera_specs(
    n_cameras: int,
    *,
    model: SimDeviceModel | None = None,
    clock_seed: int | None = 0,
    faults: dict[str, FaultPlan] | None = None,
) -> list[SimCameraSpec]:
    """Cameras named like the generated rig (``cam_1``..), serials ``SIM-0001``..

    With a ``clock_seed`` every camera gets its own clock, as real ones do: an offset
    (power-up time) within 0..1000 s and a drift within ±20 ppm; None gives ideal clocks.
    ``faults`` maps a serial or user id to that camera's plan.
    """
    if not isinstance(n_cameras, int) or n_cameras < 1:
        raise ValueError(f"sim studio n_cameras must be an integer >= 1, got {n_cameras!r}")
    device = model if model is not None else SimDeviceModel()
    plans = dict(faults or {})
    if clock_seed is None:
        offsets, drifts = np.zeros(n_cameras, dtype=np.int64), np.zeros(n_cameras)
    else:
        rng = np.random.default_rng(clock_seed)
        offsets = rng.integers(0, 1_000 * 10**9, n_cameras)
        drifts = rng.uniform(-20.0, 20.0, n_cameras)
    specs = []
    for i in range(n_cameras):
        serial, user_id = f"SIM-{i + 1:04d}", f"cam_{i + 1}"
        by_serial, by_user_id = plans.pop(serial, None), plans.pop(user_id, None)
        if by_serial is not None and by_user_id is not None:
            raise ValueError(
                f"sim studio faults name camera {serial} twice: as {serial!r} and {user_id!r}"
            )
        plan = by_serial or by_user_id or NO_FAULTS
        specs.append(
            SimCameraSpec(serial, user_id, i, int(offsets[i]), float(drifts[i]), plan, device)
        )
    if plans:
        raise ValueError(f"sim studio faults name unknown cameras: {sorted(plans)}")
    return specs


def _refuse(
    spec: SimCameraSpec, feature: str, value: object, expected: str
) -> ConfigurationRefused:
    return ConfigurationRefused(f"{spec.label}: {feature} {value!r} refused: expected {expected}")


def validate_settings(
    spec: SimCameraSpec, settings: CameraSettings, source: FrameSource | None
) -> None:
    """Raise ConfigurationRefused (camera and GenICam feature named) unless the device takes it all.

    ``source`` is the fixed scene source, or None where patterns are made to measure.
    """
    model = spec.model
    width, height = (
        (model.sensor_width, model.sensor_height)
        if source is None
        else (source.width, source.height)
    )
    if settings.width != width:
        raise _refuse(spec, "Width", settings.width, f"{width} (the full sensor; no ROI)")
    if settings.height != height:
        raise _refuse(spec, "Height", settings.height, f"{height} (the full sensor; no ROI)")
    if settings.offset_x != 0:
        raise _refuse(spec, "OffsetX", settings.offset_x, "0 (the full sensor; no ROI)")
    if settings.offset_y != 0:
        raise _refuse(spec, "OffsetY", settings.offset_y, "0 (the full sensor; no ROI)")
    formats = [fmt for fmt in model.pixel_formats if fmt in CHANNELS_OF_FORMAT]
    if source is not None:
        formats = [fmt for fmt in formats if fmt is source.pixel_format]
    if settings.pixel_format not in formats:
        raise _refuse(
            spec,
            "PixelFormat",
            settings.pixel_format.value,
            "one of " + ", ".join(f.value for f in formats),
        )
    low, high = model.exposure_range_us
    if not low <= settings.exposure_us <= high:
        raise _refuse(spec, "ExposureTime", settings.exposure_us, f"{low:g}..{high:g} us")
    low, high = model.gain_range_db
    if not low <= settings.gain_db <= high:
        raise _refuse(spec, "Gain", settings.gain_db, f"{low:g}..{high:g} dB")
    busy_us = settings.exposure_us + model.readout_us
    max_rate_hz = min(model.max_frame_rate_hz, 1e6 / busy_us)
    if settings.trigger_mode is TriggerMode.OFF and settings.frame_rate_hz > max_rate_hz:
        raise _refuse(
            spec,
            "AcquisitionFrameRate",
            settings.frame_rate_hz,
            f"<= {max_rate_hz:.4g} Hz at ExposureTime {settings.exposure_us:g} us",
        )
    if settings.n_buffers > model.max_buffers:
        raise _refuse(spec, "StreamBufferCount", settings.n_buffers, f"<= {model.max_buffers}")
