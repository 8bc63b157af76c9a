"""An emulator of the trigger box on a real pseudo-terminal, speaking its framed protocol.

It follows the firmware (deploy/firmware/triggerbox/src/main.c): the same states, the
same timer quantisation of the rate, bursts of exactly N, a pulse counter, input-line
events stamped with the pulse index, and the host watchdog. Pulses run on a
``PulseTrain`` at absolute deadlines; ``subscribe`` observes them.

Misbehaviour on demand (``misbehave``): a lost reply, a reply with a bad CRC, an error
reply, a hang-up, bursts that overshoot; ``go_silent`` for a box that answers nothing;
``boot_delay_s`` for an Arduino that ignores the line while its bootloader runs.

    with TriggerBoxEmulator() as box:
        driver = TriggerBox(box.port)
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from types import TracebackType

from trigger.emulators.pty_port import PtyServer
from trigger.emulators.pulse_train import PulseTrain, periodic_deadlines
from trigger.emulators.triggerbox_faults import Fault, FaultPlan, garbled
from trigger.observe import Pulse, PulseListener, Subscription
from trigger.triggerbox_messages import (
    MAX_RATE_MILLIHERTZ,
    Boot,
    BoxState,
    BoxStatus,
    BurstComplete,
    Identity,
    InputEvent,
    Nak,
    RateRequest,
    StatusFlag,
    TimerPlan,
    Timing,
    WatchdogExpired,
    min_rate_millihertz,
    pack_u32,
    plan_timer,
    unpack_u8,
    unpack_u16,
    unpack_u32,
)
from trigger.triggerbox_wire import (
    PROTOCOL_VERSION,
    ErrorCode,
    Frame,
    FrameSplitter,
    MessageType,
    WireError,
    decode_frame,
    encode_frame,
)

log = logging.getLogger(__name__)

_NEEDED_LENGTH = {
    MessageType.IDENTIFY: 0, MessageType.SET_RATE: 6, MessageType.ARM: 0, MessageType.START: 4,
    MessageType.STOP: 0, MessageType.STATUS: 0, MessageType.WATCHDOG: 2,
    MessageType.HEARTBEAT: 0, MessageType.SYNC_CODE: 1,
}  # fmt: skip
_WATCHDOG_POLL_S = 0.005


class TriggerBoxEmulator:
    """The box behind ``.port`` once started (``start()`` or ``with``)."""

    def __init__(
        self,
        *,
        name: str = "OMS-TriggerBox/emulator",
        firmware_version: tuple[int, int, int] = (1, 0, 0),
        protocol_version: int = PROTOCOL_VERSION,
        f_cpu_hz: int = 16_000_000,
        input_lines: int = 4,
        boot_delay_s: float = 0.0,
    ) -> None:
        self.identity = Identity(
            protocol_version, firmware_version, f_cpu_hz, min_rate_millihertz(f_cpu_hz), MAX_RATE_MILLIHERTZ,
            input_lines, name,
        )  # fmt: skip
        self.boot_delay_s = boot_delay_s
        self.pulses = PulseTrain(name="triggerbox emulator pulses")
        self.pulses.subscribe(self._on_pulse)
        self._lock = threading.RLock()
        self._splitter = FrameSplitter()
        self._server: PtyServer | None = None
        self._faults = FaultPlan()
        self._extra_pulses = 0
        self._state = BoxState.IDLE
        self._plan: TimerPlan | None = None
        self._count = 0
        self._target = 0
        self._start_ns: int | None = None
        self._watchdog_ms = 0
        self._tripped = False
        self._sync_code = True
        self._event_seq = 0
        self._rx_errors = 0
        self._last_host_s = time.monotonic()
        self._ready_at_s = 0.0
        self._closing = threading.Event()
        self._helpers: list[threading.Thread] = []
        self.commands: list[MessageType] = []  # every command received, in order

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> TriggerBoxEmulator:
        if self._server is not None:
            return self
        self._ready_at_s = time.monotonic() + self.boot_delay_s
        self._server = PtyServer(self, name="triggerbox emulator")
        self._spawn(self._boot, "triggerbox emulator boot")
        self._spawn(self._watchdog_loop, "triggerbox emulator watchdog")
        return self

    @property
    def port(self) -> str:
        if self._server is None:
            raise RuntimeError("the trigger box emulator is not started: call start() first")
        return self._server.port

    def close(self) -> None:
        """Stop pulsing and serving; release the pty and every thread. Idempotent."""
        self._closing.set()
        while self._helpers:  # a hang-up helper may still be added while these end
            self._helpers.pop().join()
        self.pulses.close()
        if self._server is not None:
            self._server.close()

    def __enter__(self) -> TriggerBoxEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- what a test can see and do -------------------------------------------------------

    @property
    def state(self) -> BoxState:
        with self._lock:
            return self._state

    @property
    def running(self) -> bool:
        return self.state is BoxState.RUNNING

    @property
    def pulse_count(self) -> int:
        with self._lock:
            return self._count

    def subscribe(self, listener: PulseListener) -> Subscription:
        """Hear every pulse on the output line (a ``Pulse``, on the pulse thread)."""
        return self.pulses.subscribe(listener)

    def misbehave(
        self,
        fault: Fault,
        *,
        on: MessageType | None = None,
        times: int = 1,
        code: ErrorCode = ErrorCode.BAD_STATE,
    ) -> None:
        """The next ``times`` commands of type ``on`` (any type when None) meet ``fault``."""
        with self._lock:
            self._faults.add(fault, on=on, times=times, code=code)

    def overshoot_bursts(self, extra_pulses: int) -> None:
        """Emit ``extra_pulses`` more than each burst asks (a peer box's known failure)."""
        with self._lock:
            self._extra_pulses = extra_pulses

    def go_silent(self, silent: bool = True) -> None:
        self._require_server().go_silent(silent)

    def drop_connection(self) -> None:
        self._require_server().drop_connection()

    def reset(self) -> None:
        """The AVR resets (brown-out, a DTR pulse): output off, settings gone, EVENT_BOOT."""
        with self._lock:
            self.pulses.halt()
            self._state, self._plan, self._count, self._target = BoxState.IDLE, None, 0, 0
            self._watchdog_ms, self._tripped, self._start_ns, self._event_seq = 0, False, None, 0
        self._send_event(MessageType.EVENT_BOOT, Boot(reset_flags=0x02).pack())

    def set_input(self, line: int, level: bool) -> None:
        """An input line changes level: the box reports it with the current pulse index."""
        if not 0 <= line < self.identity.input_lines:
            raise ValueError(
                f"input line must be within 0..{self.identity.input_lines - 1}, got {line!r}"
            )
        with self._lock:
            index = self._count - 1 if self._count else None
            event = InputEvent(line, level, index, self._us_since_start())
        self._send_event(MessageType.EVENT_INPUT, event.pack())

    # -- the ByteHandler that PtyServer serves ----------------------------------------------

    def feed(self, data: bytes) -> bytes:
        if time.monotonic() < self._ready_at_s:
            return b""  # the bootloader has the line: bytes vanish
        replies = bytearray()
        for encoded in self._splitter.feed(data):
            try:
                frame = decode_frame(encoded)
            except WireError as exc:
                log.warning("trigger box emulator discarded a frame: %s", exc)
                with self._lock:
                    self._rx_errors += 1
                continue
            replies += self._answer(frame)
        return bytes(replies)

    def _answer(self, frame: Frame) -> bytes:
        with self._lock:
            self._last_host_s = time.monotonic()
            fault = self._faults.take(frame.type)
            if fault is not None and fault.fault is Fault.ERROR_REPLY:
                return self._reply(MessageType.NAK, frame.seq, Nak(frame.type, fault.code).pack())
            reply_type, payload = self._execute(frame)
            if fault is None:
                return self._reply(reply_type, frame.seq, payload)
            if fault.fault is Fault.GARBLED_REPLY:
                return garbled(Frame(reply_type, frame.seq, payload))
            if fault.fault is Fault.DROP_CONNECTION:
                self._spawn(self._require_server().drop_connection, "triggerbox emulator hang-up")
            return b""  # NO_REPLY, or the line is about to go down

    def _execute(self, frame: Frame) -> tuple[MessageType, bytes]:
        """Carry out one command as the firmware does; (reply type, reply payload)."""
        if frame.version != PROTOCOL_VERSION:
            return MessageType.NAK, Nak(frame.type, ErrorCode.BAD_VERSION).pack()
        try:
            command = MessageType(frame.type)
            needed = _NEEDED_LENGTH[command]
        except (ValueError, KeyError):
            return MessageType.NAK, Nak(frame.type, ErrorCode.UNKNOWN_TYPE).pack()
        self.commands.append(command)
        if len(frame.payload) < needed:
            return MessageType.NAK, Nak(command, ErrorCode.BAD_LENGTH).pack()
        try:
            data = self._carry_out(command, frame.payload)
        except _Refused as refusal:
            return MessageType.NAK, Nak(command, refusal.code).pack()
        return MessageType.ACK, bytes([command]) + data

    def _carry_out(self, command: MessageType, payload: bytes) -> bytes:
        if command is MessageType.IDENTIFY:
            return self.identity.pack()
        if command is MessageType.SET_RATE:
            if self._state is BoxState.RUNNING:
                raise _Refused(ErrorCode.BAD_STATE)
            request = RateRequest.unpack(payload)
            plan = plan_timer(request.rate_millihertz, request.duty, self.identity.f_cpu_hz)
            if plan is None:
                raise _Refused(ErrorCode.OUT_OF_RANGE)
            self._plan, self._state = plan, BoxState.CONFIGURED
            return Timing(plan.period_cycles, plan.high_cycles).pack()
        if command is MessageType.ARM:
            if self._plan is None or self._state is BoxState.RUNNING:
                raise _Refused(ErrorCode.BAD_STATE)
            self._state, self._count, self._target, self._tripped = BoxState.ARMED, 0, 0, False
            return b""
        if command is MessageType.START:
            if self._state is not BoxState.ARMED or self._plan is None:
                raise _Refused(ErrorCode.BAD_STATE)
            self._start(unpack_u32(payload, "START"), self._plan)
            return b""
        if command is MessageType.STOP:
            self._halt()
            self._state = BoxState.IDLE if self._plan is None else BoxState.CONFIGURED
            self._tripped = False
            return pack_u32(self._count)
        if command is MessageType.STATUS:
            return self._status().pack()
        if command is MessageType.WATCHDOG:
            timeout_ms = unpack_u16(payload, "WATCHDOG")
            if timeout_ms and not 10 <= timeout_ms <= 60_000:
                raise _Refused(ErrorCode.OUT_OF_RANGE)
            self._watchdog_ms = timeout_ms
            return b""
        if command is MessageType.SYNC_CODE:
            self._sync_code = bool(unpack_u8(payload, "SYNC_CODE"))
        return b""  # SYNC_CODE, HEARTBEAT

    def _start(self, pulses: int, plan: TimerPlan) -> None:
        period_s = plan.period_cycles / self.identity.f_cpu_hz
        self._target = pulses
        self._state = BoxState.RUNNING
        self._start_ns = time.monotonic_ns()
        total = pulses + self._extra_pulses if pulses else None
        self.pulses.run(periodic_deadlines(self._start_ns, period_s, total))

    def _halt(self) -> None:
        """Stop the train; a rising edge already out counts even if its listener is late."""
        self.pulses.halt()
        if self._state is BoxState.RUNNING:
            self._count = max(self._count, self.pulses.pulses_emitted)

    def _status(self) -> BoxStatus:
        flags = StatusFlag(0)
        if self._watchdog_ms:
            flags |= StatusFlag.WATCHDOG_ENABLED
        if self._tripped:
            flags |= StatusFlag.WATCHDOG_TRIPPED
        if self._sync_code:
            flags |= StatusFlag.SYNC_CODE_ENABLED
        plan = self._plan
        return BoxStatus(
            self._state, flags, self._count, self._target,
            plan.period_cycles if plan else 0, plan.high_cycles if plan else 0,
            self._us_since_start(), 0, self._rx_errors,
        )  # fmt: skip

    def _on_pulse(self, pulse: Pulse) -> None:
        """On the pulse thread: count the rising edge; end a burst after its last pulse."""
        with self._lock:
            if self._state is not BoxState.RUNNING:
                return
            self._count = pulse.index + 1
            total = self._target + self._extra_pulses
            if not self._target or self._count < total:
                return
            self._state = BoxState.CONFIGURED
            event = BurstComplete(self._count, self._us_since_start())
        self._send_event(MessageType.EVENT_BURST_COMPLETE, event.pack())

    def _watchdog_loop(self) -> None:
        while not self._closing.wait(_WATCHDOG_POLL_S):
            with self._lock:
                silent_s = time.monotonic() - self._last_host_s
                if not (self._watchdog_ms and self._state is BoxState.RUNNING):
                    continue
                if silent_s * 1000 <= self._watchdog_ms:
                    continue
                self._halt()
                self._state, self._tripped = BoxState.TRIPPED, True
                event = WatchdogExpired(self._count, self._us_since_start())
            log.info(
                "trigger box emulator: watchdog stopped the output after %d pulses", event.pulses
            )
            self._send_event(MessageType.EVENT_WATCHDOG, event.pack())

    def _boot(self) -> None:
        if self._closing.wait(self.boot_delay_s):
            return
        self._send_event(MessageType.EVENT_BOOT, Boot(reset_flags=0x02).pack())

    def _send_event(self, kind: MessageType, payload: bytes) -> None:
        with self._lock:
            seq, self._event_seq = self._event_seq, (self._event_seq + 1) & 0xFF
        server = self._server
        if server is None or not server.connected:
            return
        try:
            server.send(encode_frame(Frame(kind, seq, payload)))
        except (OSError, TimeoutError) as exc:  # nobody reads the line: the event is lost
            log.warning("trigger box emulator could not send %s: %s", kind.name, exc)

    def _us_since_start(self) -> int:
        if self._start_ns is None:
            return 0
        return ((time.monotonic_ns() - self._start_ns) // 1000) & 0xFFFF_FFFF

    def _reply(self, kind: MessageType, seq: int, payload: bytes) -> bytes:
        return encode_frame(Frame(kind, seq, payload))

    def _spawn(self, target: Callable[[], None], name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._helpers.append(thread)
        thread.start()

    def _require_server(self) -> PtyServer:
        if self._server is None:
            raise RuntimeError("the trigger box emulator is not started: call start() first")
        return self._server


class _Refused(Exception):
    def __init__(self, code: ErrorCode) -> None:
        super().__init__(code.name)
        self.code = code
