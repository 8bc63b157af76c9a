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

from acquisition.cameras.frame_source import FrameSource
from acquisition.cameras.lifecycle import CameraState, Lifecycle
from acquisition.cameras.preflight import PreflightInputs, judge_preflight
from acquisition.cameras.protocol import (
    CameraSettings,
    DeviceInfo,
    DeviceLost,
    FetchTimeout,
    Frame,
    FrameStatus,
    PreflightReport,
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
from trigger.sim_bus import SimulatedTriggerBus
from trigger.sim_clock import ManualClock, SimClock

logger = logging.getLogger(__name__)

DUPLICATE_GAP_NS = 100_000  # a duplicated frame arrives 0.1 ms after the original
SIMULATED_TEMPERATURE_C = 42.0


@dataclass(frozen=True, slots=True)
class _Delivery:
    frame_id: int
    exposure_index: int
    device_timestamp_ns: int
    host_receive_ns: int
    status: FrameStatus = FrameStatus.COMPLETE


class SimCamera:
    """A ``Camera`` of the simulated studio; opened through ``SimBackend.open``."""

    def __init__(
        self,
        spec: SimCameraSpec,
        info: DeviceInfo,
        *,
        clock: SimClock,
        bus: SimulatedTriggerBus | None,
        source: FrameSource | None,
        pattern_for: Callable[[CameraSettings], FrameSource],
        on_disconnect: Callable[[SimCameraSpec, int], None],
        on_close: Callable[[SimCameraSpec], None],
    ) -> None:
        self._spec = spec
        self._info = info
        self._clock = clock
        self._bus = bus
        self._fixed_source = source  # the scene; None: test patterns made to measure
        self._pattern_for = pattern_for
        self._on_disconnect = on_disconnect
        self._on_close = on_close
        self._cond = threading.Condition()
        self._lifecycle = Lifecycle(f"{spec.serial} ({spec.user_id})")
        self._settings = CameraSettings(
            width=spec.model.sensor_width, height=spec.model.sensor_height
        )
        self._source: FrameSource | None = None
        self._next_frame_id = spec.model.counter_start
        self._generation = 0  # bumped by start/stop: releases of older frames are ignored
        self._counts = dict.fromkeys(SimCameraCounters.__dataclass_fields__, 0)
        self._reset_stream()
        if bus is not None:
            bus.subscribe(self._on_pulse)
        clock.add_listener(self._on_clock_jump)

    # --- Camera protocol ----------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def settings(self) -> CameraSettings:
        return self._settings

    @property
    def state(self) -> CameraState:
        return self._lifecycle.state

    def configure(self, settings: CameraSettings) -> None:
        with self._cond:
            self._check("configure")
            validate_settings(self._spec, settings, self._fixed_source)
            self._source = self._source_of(settings)
            self._settings = settings
            self._lifecycle.advance("configure")

    def preflight(self, trigger_rate_hz: float) -> PreflightReport:
        with self._cond:
            self._check("preflight")
            settings, model = self._settings, self._spec.model
            problems: list[str] = []
            if settings.trigger_mode is TriggerMode.OFF:
                problems.append(
                    f"TriggerMode Off: the camera free-runs at {settings.frame_rate_hz:g} Hz "
                    "and ignores the trigger"
                )
            elif settings.trigger_source is not TriggerSource.LINE0:
                problems.append(
                    f"TriggerSource {settings.trigger_source.value} is not wired: "
                    "the simulated trigger bus drives Line0"
                )
            elif self._bus is None:
                problems.append("TriggerSource Line0 is not wired to a trigger bus")
            return judge_preflight(
                PreflightInputs(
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
                    notes=("simulated camera",),
                )
            )

    def start(self) -> None:
        with self._cond:
            self._check("start")
            self._reset_stream()
            self._counts = dict.fromkeys(SimCameraCounters.__dataclass_fields__, 0)
            self._start_ns = self._clock.now_ns()
            self._generation += 1
            self._lifecycle.advance("start")

    def stop(self) -> None:
        """Stop acquiring; queued and in-flight frames are flushed (legal once lost, too)."""
        with self._cond:
            self._lifecycle.check("stop")
            self._generation += 1
            self._reset_stream()
            self._lifecycle.advance("stop")
            self._cond.notify_all()

    def fetch(self, timeout_s: float) -> Frame:
        frame = self.try_fetch(timeout_s)
        if frame is None:
            raise FetchTimeout(f"{self._spec.label}: no frame within {timeout_s:g} s")
        return frame

    def try_fetch(self, timeout_s: float = 0.0) -> Frame | None:
        if timeout_s < 0:
            raise ValueError(f"{self._spec.label}: fetch timeout_s must be >= 0, got {timeout_s!r}")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._check("fetch")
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
            pixel_format=self._settings.pixel_format,
        )
        frame.bind_release(partial(self._release, generation))
        return frame

    def close(self) -> None:
        with self._cond:
            if not self._lifecycle.close():
                return
            self._reset_stream()
            self._cond.notify_all()
        if self._bus is not None:
            self._bus.unsubscribe(self._on_pulse)
        self._clock.remove_listener(self._on_clock_jump)
        self._on_close(self._spec)

    # --- what the simulation exposes beyond the protocol --------------------------------

    def counters(self) -> SimCameraCounters:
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
        return self._lifecycle.state is CameraState.STREAMING

    def _check(self, verb: str) -> None:
        """DeviceLost once disconnected, CameraStateError where ``verb`` is illegal now."""
        if self._lifecycle.state is CameraState.LOST:
            raise DeviceLost(
                f"{self._spec.label} is disconnected: cannot {verb}; close and reopen it"
            )
        self._lifecycle.check(verb)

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

    def _on_pulse(self, pulse_index: int, pulse_time_ns: int) -> None:
        with self._cond:
            settings = self._settings
            if not self._streaming or settings.trigger_mode is TriggerMode.OFF:
                return
            if settings.trigger_source is not TriggerSource.LINE0:
                return  # only Line0 is wired to the bus
            edge_ns = pulse_time_ns
            high_ns = None if self._bus is None else self._bus.pulse_high_ns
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
        model, settings = self._spec.model, self._settings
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
        settings = self._settings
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
        if self._settings.trigger_mode is TriggerMode.OFF:
            events.append(
                self._start_ns + round(self._free_run_index * 1e9 / self._settings.frame_rate_hz)
            )
        if not events:
            return 3600.0  # woken by a pulse, a clock jump or stop/close
        return max(0.0, (min(events) - now_ns) / 1e9)

    def _lose(self, at_ns: int, absent_ms: float) -> None:
        if self._lifecycle.state in (CameraState.LOST, CameraState.CLOSED):
            return
        logger.info("%s disconnected (absent for %g ms)", self._spec.label, absent_ms)
        self._lifecycle.lost()
        self._reset_stream()
        self._cond.notify_all()
        self._on_disconnect(self._spec, at_ns + round(absent_ms * 1e6))
