"""One simulated camera: exposes on trigger pulses (or free-runs), delivers through a queue.

No thread of its own. A pulse callback from the trigger bus records an exposure and
schedules its delivery (host receive time = exposure start + exposure + transfer
latency, later under faults, never out of order). Deliveries move into the bounded
host queue of ``n_buffers`` lazily, in time order, whenever the camera is touched
(pulse, fetch, release); a delivery that finds every buffer queued or held is lost,
as with a GenTL stream whose buffers have all been taken. Free-run exposures are
generated the same lazy way from the clock. Pixels come from the frame source only
when a frame is fetched.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from acquisition.cameras.base_camera import BaseCamera, DeviceHealth
from acquisition.cameras.frame_source import FrameSource
from acquisition.cameras.lifecycle import CameraState
from acquisition.cameras.preflight import PreflightInputs
from acquisition.cameras.protocol import (
    CameraError,
    CameraSettings,
    DeviceInfo,
    DeviceLost,
    Frame,
    FrameStatus,
    TriggerActivation,
    TriggerMode,
    TriggerSource,
)
from acquisition.cameras.sim_device import (
    SimCameraCounters,
    SimCameraSpec,
    frame_bytes,
    next_frame_id,
    validate_settings,
    without_second_half,
)
from acquisition.cameras.sim_faults import Fault, FaultKind, fault_of
from trigger.observe import EventSource, Pulse
from trigger.sim_clock import ManualClock, SimClock

logger = logging.getLogger(__name__)

DUPLICATE_GAP_NS = 100_000  # a duplicated frame arrives 0.1 ms after the original
SIMULATED_TEMPERATURE_C = 42.0
UNWIRED_LINE0 = (
    "TriggerSource Line0 is not wired to a trigger: open the camera through "
    "SimBackend(bus=...) with a pulse source (a SimulatedTriggerBus, or anything with "
    "subscribe(listener)), or configure trigger_mode=TriggerMode.OFF to free-run"
)


@dataclass(frozen=True, slots=True)
class _Delivery:
    frame_id: int
    exposure_index: int
    device_timestamp_ns: int
    host_receive_ns: int
    status: FrameStatus = FrameStatus.COMPLETE


class SimCamera(BaseCamera):
    """A ``Camera`` of the simulated studio; opened through ``SimBackend.open``.

    ``pulses`` is what drives Line0: any ``EventSource[Pulse]`` (the in-process
    ``SimulatedTriggerBus``, the simulated TTL wire's receiver, an emulator's pulse
    train); None leaves Line0 unwired.
    """

    def __init__(
        self,
        spec: SimCameraSpec,
        info: DeviceInfo,
        *,
        clock: SimClock,
        pulses: EventSource[Pulse] | None,
        source: FrameSource | None,
        pattern_for: Callable[[CameraSettings], FrameSource],
        on_disconnect: Callable[[SimCameraSpec, int], None],
        on_close: Callable[[SimCameraSpec], None],
    ) -> None:
        super().__init__(
            info,
            label=spec.label,
            lifecycle_id=f"{spec.serial} ({spec.user_id})",
            on_close=lambda _serial: on_close(spec),
        )
        self._spec = spec
        self._clock = clock
        self._pulses = pulses
        self._fixed_source = source  # the scene; None: test patterns made to measure
        self._pattern_for = pattern_for
        self._on_disconnect = on_disconnect
        self._cond = threading.Condition()  # the device's state, shared with the pulse thread
        self._settings = CameraSettings(
            width=spec.model.sensor_width, height=spec.model.sensor_height
        )
        self._source: FrameSource | None = None
        self._next_frame_id = spec.model.counter_start
        self._generation = 0  # bumped by start/stop: releases of older frames are ignored
        self._counts = dict.fromkeys(SimCameraCounters.__dataclass_fields__, 0)
        self._reset_stream()
        self._subscription = pulses.subscribe(self._on_pulse) if pulses is not None else None
        clock.add_listener(self._on_clock_jump)

    @property
    def settings(self) -> CameraSettings:
        assert self._settings is not None  # set at construction
        return self._settings

    def _lost_error(self, verb: str) -> DeviceLost:
        return DeviceLost(f"{self._spec.label} is disconnected: cannot {verb}; close and reopen it")

    # --- the device hooks ---------------------------------------------------------------

    def _device_configure(self, settings: CameraSettings) -> None:
        validate_settings(self._spec, settings, self._fixed_source)
        with self._cond:
            self._source = self._source_of(settings)

    def _device_preflight(self, settings: CameraSettings, trigger_rate_hz: float) -> PreflightInputs:
        model = self._spec.model
        problems: list[str] = []
        notes = ["simulated camera"]
        if settings.trigger_mode is TriggerMode.OFF:
            notes.append(
                f"TriggerMode Off: the camera free-runs at {settings.frame_rate_hz:g} Hz, "
                "not synchronised to the trigger"
            )
        elif settings.trigger_source is not TriggerSource.LINE0:
            problems.append(
                f"TriggerSource {settings.trigger_source.value} is not wired: "
                "the simulated trigger drives Line0"
            )
        elif self._pulses is None:
            problems.append(UNWIRED_LINE0)
        return PreflightInputs(
            camera_id=self._spec.serial,
            trigger_rate_hz=trigger_rate_hz,
            payload_bytes=frame_bytes(settings),
            exposure_us=settings.exposure_us,
            readout_us=model.readout_us,
            max_frame_rate_hz=model.max_frame_rate_hz,
            link_speed_bps=model.link_speed_mbps * 1e6,
            temperature_c=SIMULATED_TEMPERATURE_C,
            packet_resends=0,
            problems=tuple(problems),
            notes=tuple(notes),
        )

    def _device_start(self, settings: CameraSettings) -> None:
        if (
            settings.trigger_mode is TriggerMode.ON
            and settings.trigger_source is TriggerSource.LINE0
            and self._pulses is None
        ):
            raise CameraError(f"{self._spec.label}: cannot start: {UNWIRED_LINE0}")
        with self._cond:
            self._reset_stream()
            self._counts = dict.fromkeys(SimCameraCounters.__dataclass_fields__, 0)
            self._start_ns = self._clock.now_ns()
            self._generation += 1

    def _device_stop(self, lost: bool) -> None:
        """Queued and in-flight frames are flushed."""
        with self._cond:
            self._generation += 1
            self._reset_stream()
            self._cond.notify_all()

    def _device_pop(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._life.state is CameraState.LOST:
                    raise self._lost_error("fetch")
                if not self._streaming:
                    return None  # stopped meanwhile: the next check says so
                self._catch_up(self._clock.now_ns())
                if self._queue:
                    delivery = self._queue.popleft()
                    self._held += 1
                    generation, source = self._generation, self._source
                    break
                remaining_s = deadline - time.monotonic()
                if remaining_s <= 0:
                    return None
                self._cond.wait(min(remaining_s, self._seconds_to_next_event()))
        assert source is not None  # streaming implies configured
        pixels = source.frame(self._spec.index, delivery.exposure_index)
        if delivery.status is FrameStatus.INCOMPLETE:
            pixels = without_second_half(pixels)
        frame = Frame(
            camera_id=self._spec.serial,
            frame_id=delivery.frame_id,
            device_timestamp_ns=delivery.device_timestamp_ns,
            host_receive_ns=delivery.host_receive_ns,
            status=delivery.status,
            pixels=pixels,
            pixel_format=self.settings.pixel_format,
        )
        frame.bind_release(partial(self._release, generation))
        return frame

    def _device_health(self) -> DeviceHealth:
        return DeviceHealth(
            packet_resends=0,
            temperature_c=SIMULATED_TEMPERATURE_C,
            link_speed_mbps=self._spec.model.link_speed_mbps,
        )

    def _device_close(self, state: CameraState) -> None:
        with self._cond:
            self._reset_stream()
            self._cond.notify_all()
        if self._subscription is not None:
            self._subscription.close()
        self._clock.remove_listener(self._on_clock_jump)

    # --- what the simulation exposes beyond the protocol --------------------------------

    def device_counters(self) -> SimCameraCounters:
        """The simulated device's ground truth since ``start`` (exposures, missed pulses,
        losses by cause): what tests check ``health()`` against; telemetry reads ``health()``."""
        with self._cond:
            return SimCameraCounters(**self._counts)

    def disconnect(self, absent_ms: float = 0.0) -> None:
        """Pull the cable now (as the DISCONNECT fault does at a pulse)."""
        with self._cond:
            self._lose(self._clock.now_ns(), absent_ms)

    # --- internals (callers hold self._cond) --------------------------------------------

    def _source_of(self, settings: CameraSettings) -> FrameSource:
        return self._fixed_source if self._fixed_source is not None else self._pattern_for(settings)

    @property
    def _streaming(self) -> bool:
        return self._life.state is CameraState.STREAMING

    def _reset_stream(self) -> None:
        self._in_transit: deque[_Delivery] = deque()
        self._queue: deque[_Delivery] = deque()
        self._held = 0
        self._busy_until_ns = -(1 << 62)
        self._blocked_until_ns = -(1 << 62)
        self._last_delivery_ns = -(1 << 62)
        self._free_run_index = 0
        self._start_ns = 0

    def _release(self, generation: int) -> None:
        with self._cond:
            if generation != self._generation or not self._streaming:
                return  # a frame of an earlier acquisition: its buffer was already revoked
            self._catch_up(self._clock.now_ns())  # deliveries before now saw this buffer taken
            self._held -= 1

    def _on_clock_jump(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _on_pulse(self, pulse: Pulse) -> None:
        with self._cond:
            settings = self.settings
            if not self._streaming or settings.trigger_mode is TriggerMode.OFF:
                return
            if settings.trigger_source is not TriggerSource.LINE0:
                return  # only Line0 is wired to the pulse source
            pulse_index, pulse_time_ns = pulse.index, pulse.edge_time_ns
            edge_ns = pulse_time_ns
            # how long the line stays high, where the source says (the sim bus does)
            high_ns = getattr(self._pulses, "pulse_high_ns", None)
            if (
                settings.trigger_activation is TriggerActivation.FALLING_EDGE
                and high_ns is not None
            ):
                edge_ns += high_ns
            self._exposure_event(pulse_index, edge_ns)
            self._catch_up(max(self._clock.now_ns(), pulse_time_ns))
            self._cond.notify_all()

    def _exposure_event(self, exposure_index: int, edge_ns: int) -> None:
        """A trigger edge (or free-run tick) reaches the sensor: expose, or not, per the faults."""
        faults = self._spec.faults.faults_at(exposure_index, self._spec.index)
        disconnect = fault_of(faults, FaultKind.DISCONNECT)
        if disconnect is not None:
            self._lose(edge_ns, disconnect.duration_ms)
            return
        if fault_of(faults, FaultKind.MISSED_PULSE) is not None or edge_ns < self._busy_until_ns:
            self._counts["missed_pulses"] += 1
            return
        self._expose(exposure_index, edge_ns, faults)

    def _expose(self, exposure_index: int, start_ns: int, faults: tuple[Fault, ...]) -> None:
        model, settings = self._spec.model, self.settings
        exposure_ns = round(settings.exposure_us * 1e3)
        frame_id = self._next_frame_id
        self._next_frame_id = next_frame_id(frame_id, model.counter_bits)
        self._busy_until_ns = start_ns + exposure_ns + round(model.readout_us * 1e3)
        self._counts["exposures"] += 1
        if fault_of(faults, FaultKind.LOST_IN_TRANSPORT) is not None:
            self._counts["lost_in_transport"] += 1
            return
        arrival_ns = start_ns + exposure_ns + round(model.transfer_latency_us * 1e3)
        late = fault_of(faults, FaultKind.LATE_DELIVERY)
        if late is not None:
            arrival_ns += round(late.duration_ms * 1e6)
        stall = fault_of(faults, FaultKind.STALL)
        if stall is not None:  # delivery stops from this frame on, until the stall ends
            self._blocked_until_ns = max(
                self._blocked_until_ns, arrival_ns + round(stall.duration_ms * 1e6)
            )
        arrival_ns = max(arrival_ns, self._blocked_until_ns, self._last_delivery_ns)
        status = FrameStatus.COMPLETE
        if fault_of(faults, FaultKind.INCOMPLETE) is not None:
            status = FrameStatus.INCOMPLETE
            self._counts["incomplete"] += 1
        delivery = _Delivery(
            frame_id, exposure_index, self._spec.device_timestamp_ns(start_ns), arrival_ns, status
        )
        self._in_transit.append(delivery)
        self._last_delivery_ns = arrival_ns
        if fault_of(faults, FaultKind.DUPLICATE_DELIVERY) is not None:
            self._counts["duplicated"] += 1
            self._last_delivery_ns = arrival_ns + DUPLICATE_GAP_NS
            self._in_transit.append(
                dataclasses.replace(delivery, host_receive_ns=self._last_delivery_ns)
            )

    def _catch_up(self, now_ns: int) -> None:
        """Run the device up to ``now_ns``: free-run exposures, then arrivals into the host queue."""
        if not self._streaming:
            return
        settings = self.settings
        if settings.trigger_mode is TriggerMode.OFF:
            period_ns = 1e9 / settings.frame_rate_hz
            while self._streaming:
                tick_ns = self._start_ns + round(self._free_run_index * period_ns)
                if tick_ns > now_ns:
                    break
                self._exposure_event(self._free_run_index, tick_ns)
                self._free_run_index += 1
        n_buffers = settings.n_buffers
        while self._in_transit and self._in_transit[0].host_receive_ns <= now_ns:
            delivery = self._in_transit.popleft()
            if len(self._queue) + self._held >= n_buffers:
                self._counts["lost_no_buffer"] += 1
                logger.debug(
                    "%s: frame %d lost: no free buffer", self._spec.label, delivery.frame_id
                )
            else:
                self._queue.append(delivery)
                self._counts["delivered"] += 1

    def _seconds_to_next_event(self) -> float:
        """How long a fetch may sleep before the device has something to do (real time only)."""
        if isinstance(self._clock, ManualClock):
            return 3600.0  # synthetic time moves only by a jump, which notifies
        now_ns = self._clock.now_ns()
        events = [self._in_transit[0].host_receive_ns] if self._in_transit else []
        if self.settings.trigger_mode is TriggerMode.OFF:
            events.append(
                self._start_ns + round(self._free_run_index * 1e9 / self.settings.frame_rate_hz)
            )
        if not events:
            return 3600.0  # woken by a pulse, a clock jump or stop/close
        return max(0.0, (min(events) - now_ns) / 1e9)

    def _lose(self, at_ns: int, absent_ms: float) -> None:
        if self._life.state in (CameraState.LOST, CameraState.CLOSED):
            return
        logger.info("%s disconnected (absent for %g ms)", self._spec.label, absent_ms)
        self._life.lost()
        self._reset_stream()
        self._cond.notify_all()
        self._on_disconnect(self._spec, at_ns + round(absent_ms * 1e6))
