"""The ``sim`` camera backend: the cameras of a simulated studio, wired to a trigger bus.

``SimBackend`` discovers and opens ``SimCamera``s (``acquisition.cameras.sim_camera``).
By default the studio has the rig's 62 cameras named ``cam_1``.. (serials
``SIM-0001``..), each with its own device clock, showing the cheap test pattern
(``PatternSource``) made to measure for the configured pixel format. Pass a
``FrameSource`` (e.g. the renderer's) to show a scene instead; pass a pulse source as
``bus`` to wire every camera's Line0 to it: a ``SimulatedTriggerBus`` (its clock then
drives the cameras, so a manual bus makes the whole studio deterministic) or anything
with ``subscribe(listener) -> Subscription`` delivering ``Pulse``s (the simulated TTL
wire's receiver).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping, Sequence

from acquisition.cameras.base_camera import match_device
from acquisition.cameras.frame_source import FrameSource, PatternSource
from acquisition.cameras.protocol import (
    CameraError,
    CameraNotFound,
    CameraSettings,
    DeviceInfo,
    PixelFormat,
)
from acquisition.cameras.sim_camera import SimCamera, SimCameraCounters
from acquisition.cameras.sim_device import SimCameraSpec, SimDeviceModel, studio_camera_specs
from acquisition.cameras.sim_faults import FaultPlan
from trigger.observe import EventSource, Pulse
from trigger.sim_clock import MonotonicClock, SimClock

__all__ = ["SimBackend", "SimCamera", "SimCameraCounters"]

logger = logging.getLogger(__name__)

DEFAULT_STUDIO_CAMERAS = 62


class SimBackend:
    """A ``CameraBackend`` over a simulated studio."""

    name = "sim"

    def __init__(
        self,
        n_cameras: int = DEFAULT_STUDIO_CAMERAS,
        *,
        cameras: Sequence[SimCameraSpec] | None = None,
        bus: EventSource[Pulse] | None = None,
        source: FrameSource | None = None,
        clock: SimClock | None = None,
        model: SimDeviceModel | None = None,
        faults: Mapping[str, FaultPlan] | None = None,
        clock_seed: int | None = 0,
    ) -> None:
        """``cameras`` replaces the generated studio (then ``n_cameras``, ``model``,
        ``faults`` and ``clock_seed`` do not apply); ``faults`` maps a serial or user id
        to its plan; ``clock`` defaults to the bus's clock (where it has one), else real
        time. Serials must be unique; two cameras may share a user id (real ones can), and
        opening by it is then an error naming both."""
        if cameras is not None:
            specs = list(cameras)
            if not specs:
                raise ValueError("sim backend cameras must name at least one camera, got none")
        else:
            specs = studio_camera_specs(
                n_cameras, model=model, clock_seed=clock_seed, faults=dict(faults or {})
            )
        serials = [spec.serial for spec in specs]
        duplicated = sorted({key for key in serials if serials.count(key) > 1})
        if duplicated:
            raise ValueError(f"sim backend cameras must have unique serials, repeated: {duplicated}")
        bus_clock = getattr(bus, "clock", None)
        if bus_clock is not None and clock is not None and clock is not bus_clock:
            raise ValueError("sim backend clock must be the bus's clock when a bus is given")
        self._specs = specs
        self._bus = bus
        self._source = source
        self._clock: SimClock = (
            clock if clock is not None else (bus_clock if bus_clock is not None else MonotonicClock())
        )
        self._lock = threading.Lock()
        self._open: dict[str, SimCamera] = {}  # serial -> open camera
        self._absent_until_ns: dict[str, int] = {}  # serial -> when a disconnected device is back
        self._patterns: dict[tuple[int, int, PixelFormat], PatternSource] = {}

    @property
    def cameras(self) -> tuple[SimCameraSpec, ...]:
        return tuple(self._specs)

    def discover(self) -> list[DeviceInfo]:
        now_ns = self._clock.now_ns()
        with self._lock:
            return [self._info(spec) for spec in self._specs if self._present(spec, now_ns)]

    def open(self, serial_or_user_id: str) -> SimCamera:
        now_ns = self._clock.now_ns()
        with self._lock:
            present = [s for s in self._specs if self._present(s, now_ns)]
            info = match_device([self._info(s) for s in present], serial_or_user_id, self.name)
            spec = None if info is None else next(s for s in present if s.serial == info.serial)
            if spec is None:
                found = ", ".join(
                    f"{s.serial} ({s.user_id})" for s in self._specs if self._present(s, now_ns)
                )
                raise CameraNotFound(
                    f"sim: no camera with serial or user id {serial_or_user_id!r}; found: {found or 'none'}"
                )
            if spec.serial in self._open:
                raise CameraError(f"{spec.label} is already open: close it first")
            camera = SimCamera(
                spec,
                self._info(spec),
                clock=self._clock,
                pulses=self._bus,
                source=self._source,
                pattern_for=self._pattern_for,
                on_disconnect=self._disconnected,
                on_close=self._closed,
            )
            self._open[spec.serial] = camera
        logger.debug("opened %s", spec.label)
        return camera

    def unplug(self, serial_or_user_id: str) -> None:
        """Pull the camera's cable: an open one is lost (DeviceLost), and it is absent from
        discovery until ``plug_in``."""
        spec = self._spec_named(serial_or_user_id)
        with self._lock:
            self._absent_until_ns[spec.serial] = 1 << 62
            camera = self._open.get(spec.serial)
        if camera is not None:
            camera.disconnect(0.0)
            with self._lock:  # the camera's own disconnect set a return time: keep it absent
                self._absent_until_ns[spec.serial] = 1 << 62

    def plug_in(self, serial_or_user_id: str) -> None:
        """Put the cable back: the camera can be discovered and opened again."""
        spec = self._spec_named(serial_or_user_id)
        with self._lock:
            self._absent_until_ns.pop(spec.serial, None)

    def _spec_named(self, serial_or_user_id: str) -> SimCameraSpec:
        spec = next((s for s in self._specs if serial_or_user_id in (s.serial, s.user_id)), None)
        if spec is None:
            raise CameraNotFound(f"sim: no camera with serial or user id {serial_or_user_id!r}")
        return spec

    def close(self) -> None:
        """Close every camera still open (the studio itself holds nothing else)."""
        with self._lock:
            cameras = list(self._open.values())
        for camera in cameras:
            camera.close()

    # --- callbacks from the cameras -----------------------------------------------------

    def _disconnected(self, spec: SimCameraSpec, back_at_ns: int) -> None:
        with self._lock:
            self._absent_until_ns[spec.serial] = back_at_ns

    def _closed(self, spec: SimCameraSpec) -> None:
        with self._lock:
            self._open.pop(spec.serial, None)

    # --- internals ----------------------------------------------------------------------

    def _present(self, spec: SimCameraSpec, now_ns: int) -> bool:
        return now_ns >= self._absent_until_ns.get(spec.serial, now_ns)

    def _info(self, spec: SimCameraSpec) -> DeviceInfo:
        return DeviceInfo(
            backend=self.name,
            serial=spec.serial,
            model=spec.model.model,
            vendor=spec.model.vendor,
            user_id=spec.user_id,
            address=f"sim://{spec.index}",
        )

    def _pattern_for(self, settings: CameraSettings) -> FrameSource:
        """One shared pattern per size and format: every camera views the same array."""
        key = (settings.width, settings.height, settings.pixel_format)
        with self._lock:
            pattern = self._patterns.get(key)
            if pattern is None:
                n_sources = max(spec.index for spec in self._specs) + 1
                pattern = PatternSource(
                    settings.width, settings.height, settings.pixel_format, n_sources
                )
                self._patterns[key] = pattern
            return pattern
