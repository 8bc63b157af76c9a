"""Driver of the microcontroller trigger box (firmware in deploy/firmware/triggerbox).

Protocol: docs/triggerbox-protocol.md. The box counts its pulses, so ``status()`` reports
the exact number emitted, and a burst of N is exactly N (checked against the box's
count when it reports the burst complete). Opening the port resets an Arduino, so the
driver asks for the box's identity repeatedly until it answers (no fixed sleep).
Input-line events arrive stamped with the pulse (trigger) index and the time since
START; ``events()`` drains them, ``subscribe(listener)`` sees each as it comes (on the
reader thread; ``trigger.observe``). The verbs follow ``TRANSITIONS``, judged by the
state the box itself reports: ``configure`` while running stops the output first, as the
33120A does, so configure, arm, start is a restart from any state.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import TracebackType
from typing import TypeVar

from trigger.error_log import ErrorLog
from trigger.observe import Subscription
from trigger.protocol import (
    TriggerConfig,
    TriggerConfigurationError,
    TriggerError,
    TriggerProtocolError,
    TriggerState,
    TriggerStatus,
    TriggerTimeout,
    WrongInstrument,
)
from trigger.transitions import Transition, TransitionTable
from trigger.triggerbox_events import EventQueue
from trigger.triggerbox_link import TriggerBoxLink
from trigger.triggerbox_messages import (
    Boot,
    BoxEvent,
    BoxState,
    BoxStatus,
    BurstComplete,
    Identity,
    InputEvent,
    RateRequest,
    StatusFlag,
    Timing,
    WatchdogExpired,
    pack_u16,
    pack_u32,
    plan_timer,
    unpack_u32,
    unwrap_us,
)
from trigger.triggerbox_wire import PROTOCOL_VERSION, MessageType, WireError

log = logging.getLogger(__name__)

NAME_PREFIX = "OMS-TriggerBox"
MIN_FIRMWARE = (1, 0, 0)
TTL_HIGH_V, TTL_LOW_V = 5.0, 0.0
MAX_BURST = 0xFFFF_FFFF
_Reply = TypeVar("_Reply")
_BOX_TO_TRIGGER_STATE = {
    BoxState.IDLE: TriggerState.IDLE,
    BoxState.CONFIGURED: TriggerState.CONFIGURED,
    BoxState.ARMED: TriggerState.ARMED,
    BoxState.RUNNING: TriggerState.RUNNING,
    BoxState.TRIPPED: TriggerState.FAULT,
}
_OPEN = frozenset(set(TriggerState) - {TriggerState.CLOSED})
TRANSITIONS = TransitionTable({
    "identify": Transition(_OPEN, None),
    "configure": Transition(_OPEN, TriggerState.CONFIGURED),  # a running box is stopped first
    "arm": Transition(
        frozenset({TriggerState.CONFIGURED, TriggerState.ARMED, TriggerState.FAULT}), TriggerState.ARMED
    ),
    "start": Transition(frozenset({TriggerState.CONFIGURED, TriggerState.ARMED}), TriggerState.RUNNING),
})
DEFAULT_BAUDRATE = 115200
DEFAULT_TIMEOUT_S = 0.5
DEFAULT_BOOT_TIMEOUT_S = 3.0


def check_seconds(name: str, value: float) -> float:
    """A duration in seconds must be a finite number > 0 (inf would overflow a serial timeout)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{name} must be a finite number of seconds > 0, got {value!r}")
    return float(value)


class TriggerBox:
    """A TriggerGenerator on the trigger box's serial port."""

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        boot_timeout_s: float = DEFAULT_BOOT_TIMEOUT_S,
        identify_retry_s: float = 0.25,
        watchdog_s: float | None = None,
        max_events: int = 10_000,
    ) -> None:
        """``port`` is a device path or a pyserial URL (``socket://host:port``,
        ``rfc2217://``, ``loop://``); ``timeout_s`` bounds each reply, ``boot_timeout_s``
        the first IDENTIFY (an Arduino resets when its port opens)."""
        for name, value in (("timeout_s", timeout_s), ("boot_timeout_s", boot_timeout_s),
                            ("identify_retry_s", identify_retry_s)):  # fmt: skip
            check_seconds(f"trigger box {name}", value)
        self.port = port
        self.timeout_s = float(timeout_s)
        self._events = EventQueue(port, max_events)
        self._errors = ErrorLog()
        self._fault = False
        self._closed = False
        self._rate_hz: float | None = None
        self._period_s: float | None = None
        self._pulses_requested: int | None = None
        self._heartbeat_stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._link = TriggerBoxLink(port, baudrate=baudrate, on_event=self._receive_event)
        try:
            self.identity = self._handshake(boot_timeout_s, identify_retry_s)
            if watchdog_s is not None:
                self.enable_watchdog(watchdog_s)
        except BaseException:
            self.close()
            raise

    # -- the TriggerGenerator verbs ---------------------------------------------------

    def identify(self) -> str:
        self._require_open("identify")
        identity = self._check_identity(self._query(MessageType.IDENTIFY, Identity.unpack))
        return f"{identity.name} firmware {identity.firmware}"

    def configure(self, config: TriggerConfig) -> None:
        """Write the rate; a running box is stopped first (configure, arm, start restarts)."""
        self._require_open("configure")
        with self._stopped_on_failure():
            self._check_config(config)
            if self._box_status().state is BoxState.RUNNING:
                self._request(MessageType.STOP)
            request = RateRequest.from_hz(config.rate_hz, config.duty_cycle)
            timing = self._query(MessageType.SET_RATE, Timing.unpack, request.pack())
            self._period_s = timing.period_cycles / self.identity.f_cpu_hz
            self._rate_hz = 1.0 / self._period_s
            self._fault = False
            log.info(
                "trigger box on %s: %.6f Hz (asked %g Hz)", self.port, self._rate_hz, config.rate_hz
            )

    def arm(self) -> None:
        """Load the box's timer and clear its counter; returns once the box has acknowledged."""
        self._require_open("arm")
        TRANSITIONS.check("arm", self._state_of(self._box_status()), self._device)
        with self._stopped_on_failure():
            self._request(MessageType.ARM)
            self._fault = False

    def start(self, pulses: int | None = None) -> None:
        self._require_open("start")
        if pulses is not None and not (
            isinstance(pulses, int) and not isinstance(pulses, bool) and 1 <= pulses <= MAX_BURST
        ):
            raise TriggerConfigurationError(
                f"{self._device}: the number of pulses must be a whole number within "
                f"1..{MAX_BURST} (leave it out to free-run), got {pulses!r}"
            )
        box = self._box_status()
        TRANSITIONS.check("start", self._state_of(box), self._device)
        with self._stopped_on_failure():
            if box.state is not BoxState.ARMED:
                self._request(MessageType.ARM)
            self._pulses_requested = pulses
            self._request(MessageType.START, pack_u32(pulses or 0))

    def stop(self) -> None:
        """Stop the output. A no-op once closed; raises when the box cannot be reached."""
        if self._closed:
            return
        emitted = self._query(MessageType.STOP, lambda data: unpack_u32(data, "STOP reply"))
        log.info("trigger box on %s: stopped after %d pulses", self.port, emitted)

    def status(self) -> TriggerStatus:
        if self._closed:
            return TriggerStatus(TriggerState.CLOSED, self._rate_hz, self._pulses_requested, None, True,
                                 self._errors.entries(), "closed")  # fmt: skip
        box = self._box_status()
        errors = list(self._errors.entries())
        if box.events_dropped:
            errors.append(f"the box dropped {box.events_dropped} input events (queue full)")
        if box.rx_errors:
            errors.append(f"the box discarded {box.rx_errors} corrupt frames from the host")
        state = self._state_of(box)
        requested = None if box.state is BoxState.IDLE or box.target == 0 else box.target
        return TriggerStatus(
            state=state,
            rate_hz=self._rate_hz,
            pulses_requested=requested,
            pulses_emitted=box.pulses,
            counts_pulses=True,
            errors=tuple(errors),
            detail=(
                f"{self.identity.name} firmware {self.identity.firmware}, box {box.state.name}, "
                f"watchdog {'on' if box.flags & StatusFlag.WATCHDOG_ENABLED else 'off'}"
            ),
        )

    def close(self) -> None:
        """Release the port; a started train keeps going (unless the box's watchdog is on)."""
        if self._closed:
            return
        self._closed = True
        self._stop_heartbeat()
        self._link.close()
        self._events.close()

    # -- beyond the protocol: watchdog, sync code, events --------------------------------

    def enable_watchdog(self, timeout_s: float) -> None:
        """The box stops pulsing when no frame came from the host for ``timeout_s``; a
        heartbeat thread keeps it fed (every third of the timeout) until disabled or closed."""
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)):
            raise ValueError(f"trigger box watchdog timeout_s must be within 0.01..60, got {timeout_s!r}")
        timeout_ms = round(timeout_s * 1000)
        if not 10 <= timeout_ms <= 60_000:
            raise ValueError(
                f"trigger box watchdog timeout_s must be within 0.01..60, got {timeout_s!r}"
            )
        self._require_open("enable the watchdog")
        self._stop_heartbeat()
        self._request(MessageType.WATCHDOG, pack_u16(timeout_ms))
        self._heartbeat_stop.clear()
        self._heartbeat = threading.Thread(
            target=self._heartbeat_loop, args=(timeout_s / 3,), name=f"triggerbox heartbeat {self.port}",
            daemon=True,
        )  # fmt: skip
        self._heartbeat.start()

    def disable_watchdog(self) -> None:
        self._require_open("disable the watchdog")
        self._stop_heartbeat()
        self._request(MessageType.WATCHDOG, pack_u16(0))

    def set_sync_code(self, enabled: bool) -> None:
        """Switch the frame-number code on the sync LED (on by default)."""
        self._require_open("set the sync code")
        self._request(MessageType.SYNC_CODE, bytes([int(enabled)]))

    def subscribe(self, listener: Callable[[BoxEvent], None]) -> Subscription:
        """Hear every event from the box as it arrives (on the reader thread; return quickly)."""
        return self._events.subscribe(listener)

    def events(self) -> list[BoxEvent]:
        """The events received since the last call, oldest first."""
        return self._events.drain()

    def wait_event(self, kind: type[BoxEvent], timeout_s: float) -> BoxEvent:
        """Take the oldest queued event of ``kind``, waiting up to ``timeout_s`` for one."""
        event = self._events.take(kind, timeout_s)
        if event is None:
            why = f" ({self._link.lost})" if self._link.lost is not None else ""
            raise TriggerTimeout(
                f"trigger box on {self.port}: no {kind.__name__} event within {timeout_s:g} s{why}"
            )
        return event

    # -- internals ----------------------------------------------------------------------

    @property
    def _device(self) -> str:
        return f"trigger box on {self.port}"

    def _state_of(self, box: BoxStatus) -> TriggerState:
        """The generator's state from the box's own report (and a rate it already had)."""
        if self._rate_hz is None and box.state is not BoxState.IDLE:
            # opened on a box another session configured (oms trigger start, then status)
            self._period_s = box.period_cycles / self.identity.f_cpu_hz
            self._rate_hz = 1.0 / self._period_s
        return TriggerState.FAULT if self._fault else _BOX_TO_TRIGGER_STATE[box.state]

    def _handshake(self, boot_timeout_s: float, retry_s: float) -> Identity:
        """IDENTIFY until the box answers: an Arduino resets when the port opens and its
        bootloader ignores the line (or prints noise) for a second or two."""
        deadline = time.monotonic() + boot_timeout_s
        attempts = 0
        while True:
            attempts += 1
            try:
                payload = self._link.request(
                    MessageType.IDENTIFY, timeout_s=min(retry_s, boot_timeout_s)
                )
                break
            except (TriggerTimeout, TriggerProtocolError) as exc:
                if time.monotonic() >= deadline:
                    raise self._handshake_failure(exc, boot_timeout_s, attempts) from None
        try:
            identity = Identity.unpack(payload)
        except WireError as exc:
            raise WrongInstrument(
                f"trigger box on {self.port}: IDENTIFY reply does not parse: {exc}"
            ) from exc
        log.info("trigger box on %s: %s firmware %s after %d tries", self.port, identity.name,
                 identity.firmware, attempts)  # fmt: skip
        return self._check_identity(identity)

    def _handshake_failure(
        self, last: TriggerError, boot_timeout_s: float, attempts: int
    ) -> TriggerError:
        """What to raise when IDENTIFY never got a good answer, judged by what came back."""
        if self._link.valid_frames and isinstance(last, TriggerProtocolError):
            return WrongInstrument(f"{last}; expected an {NAME_PREFIX} that answers IDENTIFY")
        if self._link.bytes_received and not self._link.valid_frames:
            return WrongInstrument(
                f"trigger box on {self.port}: the device answered IDENTIFY with "
                f"{self._link.bytes_received} bytes in {boot_timeout_s:g} s, not one a valid "
                f"frame; expected an {NAME_PREFIX} (another instrument, or a baud rate mismatch?)"
            )
        return TriggerTimeout(
            f"trigger box on {self.port}: no reply to IDENTIFY within {boot_timeout_s:g} s "
            f"({attempts} tries); expected an {NAME_PREFIX}"
        )

    def _check_identity(self, identity: Identity) -> Identity:
        if not identity.name.startswith(NAME_PREFIX):
            raise WrongInstrument(
                f"trigger box on {self.port}: the device identifies as {identity.name!r}; "
                f"expected a name starting with {NAME_PREFIX!r}"
            )
        if (
            identity.protocol_version != PROTOCOL_VERSION
            or identity.firmware_version < MIN_FIRMWARE
        ):
            raise WrongInstrument(
                f"trigger box on {self.port}: {identity.name} speaks protocol {identity.protocol_version} "
                f"with firmware {identity.firmware}; expected protocol {PROTOCOL_VERSION} and firmware "
                f">= {'.'.join(map(str, MIN_FIRMWARE))}"
            )
        return identity

    def _check_config(self, config: TriggerConfig) -> None:
        if (config.high_v, config.low_v) != (TTL_HIGH_V, TTL_LOW_V):
            raise TriggerConfigurationError(
                f"trigger box on {self.port}: the output is fixed 0/5 V TTL; got low_v={config.low_v!r}, "
                f"high_v={config.high_v!r}"
            )
        low_hz, high_hz = self.identity.min_rate_millihertz / 1000, self.identity.max_rate_millihertz / 1000
        if not low_hz <= config.rate_hz <= high_hz:
            raise TriggerConfigurationError(
                f"trigger box on {self.port}: rate_hz {config.rate_hz!r} is out of range; the firmware's "
                f"timer reaches {low_hz:g}..{high_hz:g} Hz"
            )
        request = RateRequest.from_hz(config.rate_hz, config.duty_cycle)
        if plan_timer(request.rate_millihertz, request.duty, self.identity.f_cpu_hz) is None:
            raise TriggerConfigurationError(
                f"trigger box on {self.port}: duty_cycle {config.duty_cycle!r} at {config.rate_hz:g} Hz "
                f"leaves the high or low phase shorter than the 40 µs the firmware needs"
            )

    @contextmanager
    def _stopped_on_failure(self) -> Iterator[None]:
        """A TriggerError inside stops the output (best effort) and says so in the error."""
        try:
            yield
        except TriggerError as exc:
            outcome = self._force_stop()
            raise type(exc)(f"{exc}; {outcome}") from exc

    def _force_stop(self) -> str:
        """Best-effort STOP after a failure; says what came of it (never raises a TriggerError)."""
        self._fault = True
        try:
            self._link.request(MessageType.STOP, timeout_s=self.timeout_s)
        except TriggerError as exc:
            log.error(
                "trigger box on %s: stop after a failure did not go through: %s", self.port, exc
            )
            return f"the stop that followed failed too ({exc})"
        return "the output was stopped"

    def _box_status(self) -> BoxStatus:
        return self._query(MessageType.STATUS, BoxStatus.unpack)

    def _query(
        self, command: MessageType, parse: Callable[[bytes], _Reply], payload: bytes = b""
    ) -> _Reply:
        """A request whose ACK carries data: a reply that does not parse is a protocol error."""
        data = self._request(command, payload)
        try:
            return parse(data)
        except WireError as exc:
            raise TriggerProtocolError(
                f"trigger box on {self.port}: the reply to {command.name} does not parse: {exc}"
            ) from exc

    def _request(self, command: MessageType, payload: bytes = b"") -> bytes:
        return self._link.request(command, payload, timeout_s=self.timeout_s)

    def _require_open(self, verb: str) -> None:
        if self._closed:
            raise TriggerError(f"trigger box on {self.port}: cannot {verb}: this session is closed")

    def _heartbeat_loop(self, interval_s: float) -> None:
        while not self._heartbeat_stop.wait(interval_s):
            try:
                self._request(MessageType.HEARTBEAT)
            except TriggerError as exc:  # recorded for status(); the box's watchdog acts on it
                self._errors.add(f"heartbeat failed: {exc}")
                log.error("trigger box on %s: heartbeat failed: %s", self.port, exc)
                if self._link.lost is not None:
                    return

    def _stop_heartbeat(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat_stop.set()
            self._heartbeat.join()
            self._heartbeat = None

    def _receive_event(self, seq: int, event: BoxEvent) -> None:
        """On the reader thread: note what the event means, then queue it."""
        if isinstance(event, Boot) and self._rate_hz is not None:
            self._fault = True
            self._errors.add(f"the box reset mid-session (reset flags 0x{event.reset_flags:02X})")
        elif isinstance(event, BurstComplete) and event.pulses != self._pulses_requested:
            self._errors.add(f"burst of {self._pulses_requested} asked, the box counted {event.pulses}")
        elif isinstance(event, WatchdogExpired):
            self._errors.add(f"the watchdog stopped the output after {event.pulses} pulses")
        elif isinstance(event, InputEvent) and self._period_s:
            event = unwrap_us(event, self._period_s)
        lost = self._events.put(seq, event)
        if lost:
            self._errors.add(f"{lost} events from the box were lost (sequence gap)")

    def __enter__(self) -> TriggerBox:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
