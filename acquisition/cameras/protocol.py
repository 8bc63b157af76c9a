"""The camera contract: what the local server asks of every backend.

One protocol for harvesters (GenTL), Aravis (GigE/USB3 Vision) and the simulated studio.
A frame's pixels are only valid inside its ``with`` block (the backend may hand out its
own buffer without copying): copy them to keep them. Reading ``pixels`` after the block
raises ``FrameReleased`` on every backend, so code that keeps frames fails on the
simulator exactly where it would corrupt data on hardware. ``health()`` is the one
snapshot telemetry reads. The trigger index is not the camera's business; the local
server assigns it from device frame ids and timestamps.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, runtime_checkable

import numpy as np


class PixelFormat(enum.Enum):
    """GenICam PixelFormat names (SFNC spelling in the value)."""

    MONO8 = "Mono8"
    BAYER_RG8 = "BayerRG8"
    RGB8 = "RGB8"
    MONO12P = "Mono12p"
    BAYER_RG12P = "BayerRG12p"


class TriggerMode(enum.Enum):
    OFF = "Off"  # free-run at the configured frame rate
    ON = "On"  # one exposure per trigger


class TriggerSource(enum.Enum):
    LINE0 = "Line0"  # the Blackfly S opto-isolated input
    LINE1 = "Line1"
    SOFTWARE = "Software"


class TriggerActivation(enum.Enum):
    RISING_EDGE = "RisingEdge"
    FALLING_EDGE = "FallingEdge"


class FrameStatus(enum.Enum):
    COMPLETE = "complete"
    INCOMPLETE = "incomplete"  # missing packets or payload
    CORRUPT = "corrupt"  # size or format does not match the configuration


@dataclass(frozen=True)
class DeviceInfo:
    """One discovered device, as ``oms cameras list`` shows it."""

    backend: str
    serial: str
    model: str
    vendor: str = ""
    user_id: str = ""
    address: str = ""


@dataclass(frozen=True)
class CameraSettings:
    """What the rig file configures for one camera; units in the names.

    Validated in ``__post_init__`` for what needs no device; a backend validates the
    rest against the device's feature ranges before writing anything.
    """

    width: int = 1280
    height: int = 1024
    offset_x: int = 0
    offset_y: int = 0
    pixel_format: PixelFormat = PixelFormat.MONO8
    exposure_us: float = 5000.0
    gain_db: float = 0.0
    frame_rate_hz: float = 30.0  # free-run rate; ignored while triggered
    trigger_mode: TriggerMode = TriggerMode.ON
    trigger_source: TriggerSource = TriggerSource.LINE0
    trigger_activation: TriggerActivation = TriggerActivation.RISING_EDGE
    n_buffers: int = 16
    packet_size: int | None = None  # GigE only: bytes per stream packet (e.g. 9000 with jumbo frames)
    inter_packet_delay: int | None = None  # GigE only: GevSCPD, in timestamp ticks

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            value = getattr(self, key)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"camera setting {key} must be a positive integer, got {value!r}")
        for key in ("offset_x", "offset_y"):
            value = getattr(self, key)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"camera setting {key} must be an integer >= 0, got {value!r}")
        if not self.exposure_us > 0:
            raise ValueError(f"camera setting exposure_us must be > 0, got {self.exposure_us!r}")
        if not self.frame_rate_hz > 0:
            raise ValueError(f"camera setting frame_rate_hz must be > 0, got {self.frame_rate_hz!r}")
        if not isinstance(self.n_buffers, int) or self.n_buffers < 2:
            raise ValueError(f"camera setting n_buffers must be an integer >= 2, got {self.n_buffers!r}")
        if self.packet_size is not None and not 576 <= self.packet_size <= 16384:
            raise ValueError(
                f"camera setting packet_size must be within 576..16384 bytes, got {self.packet_size!r}"
            )
        if self.inter_packet_delay is not None and self.inter_packet_delay < 0:
            raise ValueError(
                f"camera setting inter_packet_delay must be >= 0, got {self.inter_packet_delay!r}"
            )


class CameraError(Exception):
    """Base of every camera failure; the message names the camera."""


class CameraNotFound(CameraError):
    """The asked-for serial or user id is absent; the message lists what was found."""


class FetchTimeout(CameraError):
    """No frame arrived within the timeout."""


class IncompleteFrame(CameraError):
    """A frame arrived with missing data (raised only where the caller asked for strictness)."""


class DeviceLost(CameraError):
    """The device disconnected or stopped answering."""


class ConfigurationRefused(CameraError):
    """A setting is unsupported or out of the device's range; nothing was written."""


class FrameReleased(CameraError):
    """``pixels`` was read after the frame's buffer went back to the driver."""


class Frame:
    """One delivered frame. Use as a context manager: leaving it hands the buffer back.

    After ``release`` (leaving the ``with`` block) ``pixels`` raises ``FrameReleased``;
    the metadata stays readable.
    """

    __slots__ = (
        "_pixels",
        "_release",
        "_released",
        "camera_id",
        "device_timestamp_ns",
        "frame_id",
        "host_receive_ns",
        "pixel_format",
        "status",
    )  # fmt: skip

    def __init__(
        self,
        camera_id: str,
        frame_id: int,  # device frame counter (GigE block id: 16-bit, wraps to 1)
        device_timestamp_ns: int | None,  # None where the device has none
        host_receive_ns: int,  # time.monotonic_ns() when the host got it
        status: FrameStatus,
        pixels: np.ndarray,
        pixel_format: PixelFormat,
    ) -> None:
        self.camera_id = camera_id
        self.frame_id = frame_id
        self.device_timestamp_ns = device_timestamp_ns
        self.host_receive_ns = host_receive_ns
        self.status = status
        self.pixel_format = pixel_format
        self._pixels: np.ndarray | None = pixels
        self._release: Callable[[], None] | None = None
        self._released = False

    @property
    def pixels(self) -> np.ndarray:
        pixels = self._pixels
        if pixels is None:
            raise FrameReleased(
                f"camera {self.camera_id}: frame {self.frame_id} was released (its buffer went "
                "back to the driver); copy pixels inside the with block to keep them"
            )
        return pixels

    @property
    def released(self) -> bool:
        return self._released

    def bind_release(self, release: Callable[[], None]) -> None:
        """Called by the backend: ``release()`` requeues the buffer behind ``pixels``."""
        self._release = release

    def release(self) -> None:
        """Hand the buffer back (idempotent); ``pixels`` is unusable from now on."""
        release, self._release = self._release, None
        self._pixels = None
        self._released = True
        if release is not None:
            release()

    def __repr__(self) -> str:
        return (
            f"Frame(camera_id={self.camera_id!r}, frame_id={self.frame_id}, "
            f"status={self.status.value}, released={self._released})"
        )

    def __enter__(self) -> Frame:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()


@dataclass(frozen=True)
class PreflightReport:
    """What a camera reports before a session: problems block it, notes inform."""

    camera_id: str
    problems: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    temperature_c: float | None = None
    link_speed_mbps: float | None = None
    packet_resends: int | None = None

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(frozen=True)
class CameraHealth:
    """How a camera is doing: the one snapshot the daemon's telemetry reads.

    Counts are since the camera was opened. ``frames_lost`` counts frame ids never
    delivered (gaps, 16-bit GigE wrap understood; a frame that arrives late is not lost).
    ``None`` where the device has no such feature.
    """

    camera_id: str
    streaming: bool
    lost: bool  # the device vanished; close and reopen it
    frames_delivered: int
    frames_lost: int
    frames_incomplete: int  # delivered with a status other than COMPLETE
    packet_resends: int | None = None
    temperature_c: float | None = None
    link_speed_mbps: float | None = None
    last_frame_id: int | None = None
    last_frame_host_ns: int | None = None  # host receive time (time.monotonic_ns) of the newest frame


@runtime_checkable
class Camera(Protocol):
    """An opened camera."""

    @property
    def info(self) -> DeviceInfo: ...

    def configure(self, settings: CameraSettings) -> None:
        """Validate every setting against the device, then write them; raise ConfigurationRefused."""

    def preflight(self, trigger_rate_hz: float) -> PreflightReport:
        """Check exposure + readout fits the trigger period, the link carries the stream, health."""

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def fetch(self, timeout_s: float) -> Frame:
        """The next frame; raises FetchTimeout, DeviceLost."""

    def try_fetch(self, timeout_s: float = 0.0) -> Frame | None:
        """The next frame, or None when none arrived in time; raises DeviceLost."""

    def health(self) -> CameraHealth:
        """A snapshot of counts and device health (cheap enough to call once a second)."""

    def close(self) -> None:
        """Stop if streaming and release the device; idempotent, and never leaves the
        device marked open, even when stopping it fails."""


@runtime_checkable
class CameraBackend(Protocol):
    """A way to reach cameras: discovers and opens them."""

    name: str

    def discover(self) -> list[DeviceInfo]: ...

    def open(self, serial_or_user_id: str) -> Camera:
        """Open by serial number or user-defined name; CameraNotFound lists what was found,
        and a user id that two devices carry is an error naming both serials."""

    def close(self) -> None:
        """Close every camera still open through this backend and release its resources."""
