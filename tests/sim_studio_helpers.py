"""Helpers for the simulated-studio tests: a manual-clock studio and frame records."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from acquisition.cameras.frame_source import CAMERA_PATTERN_SHIFT, PATTERN_PERIOD, PatternSource
from acquisition.cameras.protocol import CameraSettings, FrameStatus, PixelFormat
from acquisition.cameras.sim import SimBackend, SimCamera
from acquisition.cameras.sim_device import SimDeviceModel
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

RATE_HZ = 30.0
EXPOSURE_US = 2000.0
SMALL_MODEL = SimDeviceModel(sensor_width=64, sensor_height=48)  # small frames: quick tests
SETTINGS = CameraSettings(width=64, height=48, exposure_us=EXPOSURE_US, n_buffers=64)


@dataclass(frozen=True)
class FrameRecord:
    frame_id: int
    device_timestamp_ns: int | None
    host_receive_ns: int
    status: FrameStatus
    exposure_index: int  # recovered from the pattern (mod 256), checked over the whole frame


def pulse_time_ns(t0_ns: int, index: int, rate_hz: float = RATE_HZ) -> int:
    return t0_ns + round(index * 1e9 / rate_hz)


@contextlib.contextmanager
def manual_studio(
    n_cameras: int = 2, rate_hz: float = RATE_HZ, **backend_options: Any
) -> Iterator[tuple[SimulatedTriggerBus, SimBackend]]:
    """A manual-clock bus configured at ``rate_hz`` and a backend wired to it."""
    bus = SimulatedTriggerBus(clock="manual")
    bus.configure(TriggerConfig(rate_hz=rate_hz))
    backend_options.setdefault("clock_seed", None)
    if "cameras" not in backend_options:
        backend_options.setdefault("model", SMALL_MODEL)
    backend = SimBackend(n_cameras, bus=bus, **backend_options)
    try:
        yield bus, backend
    finally:
        bus.close()


def started(backend: SimBackend, key: str, settings: CameraSettings = SETTINGS) -> SimCamera:
    camera = backend.open(key)
    camera.configure(settings)
    camera.start()
    return camera


def drain(camera: SimCamera, camera_index: int) -> list[FrameRecord]:
    """Every frame available now, released at once; the pattern of each is verified."""
    records = []
    while (frame := camera.try_fetch()) is not None:
        with frame:
            phase = int(frame.pixels.flat[0])
            exposure_index = (phase - CAMERA_PATTERN_SHIFT * camera_index) % PATTERN_PERIOD
            height, width = frame.pixels.shape[:2]
            source = _pattern(width, height, frame.pixel_format, camera_index + 1)
            if not source.verify_pattern(frame.pixels, camera_index, exposure_index):
                raise AssertionError(
                    f"frame {frame.frame_id} of camera {camera_index} fails the pattern check"
                )
            records.append(
                FrameRecord(
                    frame.frame_id,
                    frame.device_timestamp_ns,
                    frame.host_receive_ns,
                    frame.status,
                    exposure_index,
                )
            )
    return records


@functools.cache
def _pattern(width: int, height: int, pixel_format: PixelFormat, n_cameras: int) -> PatternSource:
    return PatternSource(width, height, pixel_format, n_cameras)
