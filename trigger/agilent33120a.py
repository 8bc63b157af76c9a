"""The Agilent (HP) 33120A as the studio's trigger generator, over RS-232 (SCPI).

What it writes, and why:

- ``SYST:REM`` first (RS-232 commands are unreliable in local mode), ``*CLS``, then
  ``*IDN?`` must name a 33120A.
- ``OUTP:LOAD INF``: the camera inputs are high impedance. With the default 50 Ω
  setting the instrument assumes a 50 Ω load and a camera would see twice the levels.
- Levels as ``VOLT`` (peak to peak) and ``VOLT:OFFS``: the 33120A has no VOLT:HIGH/LOW.
- Stopped means ``APPL:DC DEF,DEF,0``: the 33120A has no OUTP ON/OFF, and a 0 V DC
  level (which also ends any burst) is the one state that cannot pulse a camera.
- Free-running: ``APPL:SQU rate,amplitude,offset`` plus ``PULS:DCYC``.
- Exact counts: a triggered burst (``BM:SOUR EXT``, ``TRIG:SOUR BUS``, ``BM:NCYC n``)
  fired by ``*TRG``. It is set up at 0.1 Vpp around 0 V (below TTL, so no edge reaches a
  camera), with the start phase at the falling edge so the line idles low; the levels
  are raised amplitude first (raising the offset first would lift the idle level
  through the TTL threshold, a spurious pulse). The first rising edge comes
  (1 − duty) of a period after ``*TRG``.

After every configuration step the error queue is read: its reply is also the
handshake that paces the instrument. Any failure while configuring or starting forces
the output to 0 V DC before the error is raised. The 33120A counts no pulses: frame
accounting at the cameras is the check.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import re
import threading
import time
from collections.abc import Callable, Iterator
from typing import Concatenate, ParamSpec, TypeVar

from trigger.agilent33120a_limits import check_burst, check_config
from trigger.error_log import ErrorLog
from trigger.protocol import (
    TriggerConfig,
    TriggerConfigurationError,
    TriggerError,
    TriggerProtocolError,
    TriggerState,
    TriggerStatus,
    WrongInstrument,
)
from trigger.scpi import ScpiError, format_number, parse_error_entry, parse_number
from trigger.scpi_serial import ScpiSerialLink
from trigger.transitions import Transition, TransitionTable

log = logging.getLogger(__name__)

MODEL = "33120A"
EXPECTED_IDN = "HEWLETT-PACKARD,33120A,0,x.x-x.x-x.x"
BAUD_RATES = (300, 600, 1200, 2400, 4800, 9600)
DEFAULT_BAUDRATE = 9600
DEFAULT_TIMEOUT_S = 2.0
ERROR_QUEUE_DEPTH = 20
STOP_COMMAND = "APPL:DC DEF,DEF,0"
SETUP_AMPLITUDE = "MIN"  # 0.1 Vpp at high impedance: far below any TTL threshold
_APPLY_REPLY = re.compile(r'^"?(\w+) ([^,]+),([^,]+),([^,"]+)"?$')
_ERROR_ENTRY = 'an error-queue entry like +0,"No error"'
_OPEN = frozenset(set(TriggerState) - {TriggerState.CLOSED})
# stop is legal in every open state; status follows what the instrument reports
TRANSITIONS = TransitionTable({
    "identify": Transition(_OPEN, None),
    "configure": Transition(_OPEN, TriggerState.CONFIGURED),  # forces the output off first
    "arm": Transition(frozenset({TriggerState.CONFIGURED, TriggerState.ARMED}), TriggerState.ARMED,
                      "configure first"),
    "start": Transition(frozenset({TriggerState.ARMED}), TriggerState.RUNNING, "arm first"),
    "stop": Transition(_OPEN, None),
})


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _one_at_a_time(
    method: Callable[Concatenate[Agilent33120A, _P], _R],
) -> Callable[Concatenate[Agilent33120A, _P], _R]:
    """Hold the generator's lock for the call: one conversation on the line at a time."""

    @functools.wraps(method)
    def locked(self: Agilent33120A, *args: _P.args, **kwargs: _P.kwargs) -> _R:
        with self._lock:
            return method(self, *args, **kwargs)

    return locked


class Agilent33120A:
    """A TriggerGenerator on a 33120A; opening it identifies the instrument but changes no output."""

    counts_pulses = False

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        parity: str = "none",
        timeout_s: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        """``port``: a device path or a pyserial URL; ``timeout_s`` bounds every reply."""
        self.port = port
        self._lock = threading.RLock()
        self._link = ScpiSerialLink(
            port,
            instrument="33120A",
            baudrate=baudrate,
            parity=parity,
            stopbits=2,
            timeout_s=timeout_s,
            allowed_baudrates=BAUD_RATES,
        )
        self._state = TriggerState.IDLE
        self._config: TriggerConfig | None = None
        self._pulses_requested: int | None = None
        self._burst_started_s: float | None = None
        self._errors = ErrorLog(ERROR_QUEUE_DEPTH)  # the instrument's queue holds at most 20
        try:
            self._link.write("SYST:REM")
            self._link.write("*CLS")  # errors left from before this session are not ours
            self.identity = self.identify()
        except BaseException:
            self._link.close()
            raise

    # --- the protocol ----------------------------------------------------------------

    @_one_at_a_time
    def identify(self) -> str:
        self._require("identify")
        reply = self._link.query("*IDN?", expected=f"an identity like {EXPECTED_IDN!r}")
        fields = [f.strip() for f in reply.split(",")]
        if len(fields) != 4:
            raise TriggerProtocolError(
                f"{self.port}: reply to '*IDN?' does not parse: {reply!r} (expected four fields like {EXPECTED_IDN!r})"
            )
        if fields[1].upper() != MODEL:
            raise WrongInstrument(
                f"{self.port}: expected an Agilent 33120A (*IDN? like {EXPECTED_IDN!r}), but {reply!r} answered"
            )
        return reply

    @_one_at_a_time
    def configure(self, config: TriggerConfig) -> None:
        """Write the load and duty cycle; the output is (and stays) stopped at 0 V."""
        self._require("configure")
        check_config(config, self.port)
        with self._stopped_on_failure():
            self._send(STOP_COMMAND)
            self._send("OUTP:LOAD INF")
            self._send(f"PULS:DCYC {format_number(config.duty_cycle * 100)}")
        self._config = config
        self._pulses_requested = None
        self._state = TriggerState.CONFIGURED

    @_one_at_a_time
    def arm(self) -> None:
        """Check that the instrument is stopped and answering; nothing pulses."""
        self._require("arm")
        with self._stopped_on_failure():
            self._send(STOP_COMMAND)
        self._state = TriggerState.ARMED

    @_one_at_a_time
    def start(self, pulses: int | None = None) -> None:
        """Free-run (``pulses=None``) or give an exact burst; returns with the output running."""
        self._require("start")
        config = self._config
        assert config is not None  # armed implies configured
        if pulses is not None:
            check_burst(pulses, config.rate_hz, self.port)
        rate = format_number(config.rate_hz)
        amplitude = format_number(config.high_v - config.low_v)
        offset = format_number((config.high_v + config.low_v) / 2)
        duty = format_number(config.duty_cycle * 100)
        with self._stopped_on_failure():
            if pulses is None:
                self._send(f"APPL:SQU {rate},{amplitude},{offset}")
                self._send(f"PULS:DCYC {duty}")  # APPLy may have put it back to 50 %
            else:
                self._send(f"APPL:SQU {rate},{SETUP_AMPLITUDE},0")
                for command in (
                    "TRIG:SOUR BUS",
                    "BM:SOUR EXT",
                    f"BM:NCYC {pulses}",
                    f"BM:PHAS {format_number(config.duty_cycle * 360)}",
                    f"PULS:DCYC {duty}",
                    "BM:STAT ON",
                    f"VOLT {amplitude}",
                    f"VOLT:OFFS {offset}",
                    "*TRG",
                ):
                    self._send(command)
                self._burst_started_s = time.monotonic()
        self._pulses_requested = pulses
        self._state = TriggerState.RUNNING
        log.info(
            "%s: 33120A running at %g Hz (%s)",
            self.port,
            config.rate_hz,
            "free-running" if pulses is None else f"burst of {pulses}",
        )

    @_one_at_a_time
    def stop(self) -> None:
        """Force the output to 0 V DC. Raises on a closed generator: it can stop nothing."""
        self._require("stop")
        try:
            self._send(STOP_COMMAND)
        except TriggerError:
            self._state = TriggerState.FAULT
            raise
        self._pulses_requested = None
        self._burst_started_s = None
        self._state = TriggerState.CONFIGURED if self._config is not None else TriggerState.IDLE

    @_one_at_a_time
    def status(self) -> TriggerStatus:
        """What the instrument says it outputs (queried), with this session's settings."""
        rate = self._config.rate_hz if self._config else None
        if self._state is TriggerState.CLOSED:
            return self._status(rate, "port closed; the output was left as it was")
        match = _APPLY_REPLY.match(
            reply := self._link.query(
                "APPL?", expected='a setting like "SQU +3.0E+01,+5.0E+00,+2.5E+00"'
            )
        )
        if match is None:
            raise TriggerProtocolError(
                f"{self.port}: reply to 'APPL?' does not parse: {reply!r} (expected like \"SQU +3.0E+01,+5.0E+00,+2.5E+00\")"
            )
        shape = match.group(1).upper()
        frequency, amplitude, offset = (self._number(match.group(i), "APPL?") for i in (2, 3, 4))
        self._errors.replace([str(e) for e in self._read_errors()])
        levels = f"{offset - amplitude / 2:g}–{offset + amplitude / 2:g} V"
        if shape == "DC":
            if self._state is TriggerState.RUNNING:
                self._state = (
                    TriggerState.CONFIGURED
                )  # someone stopped it (front panel, another session)
            return self._status(rate, f"output off: DC {offset:g} V")
        if shape != "SQU":
            self._state = TriggerState.IDLE if self._state is TriggerState.RUNNING else self._state
            return self._status(
                rate, f"output is {shape} at {frequency:g} Hz, {levels}: not a trigger train"
            )
        counting = "the 33120A counts no pulses: the cameras' frame counts are the check"
        if self._link.query("BM:STAT?", expected="0 or 1") == "0":
            self._state = TriggerState.RUNNING
            return self._status(
                frequency, f"free-running square wave at {frequency:g} Hz, {levels}; {counting}"
            )
        cycles = round(
            self._number(self._link.query("BM:NCYC?", expected="a cycle count"), "BM:NCYC?")
        )
        if self._burst_started_s is None:
            self._state, self._pulses_requested = TriggerState.RUNNING, cycles
            return self._status(
                frequency,
                f"burst of {cycles} pulses at {frequency:g} Hz, {levels}; whether it has ended cannot be read back; {counting}",
            )
        left_s = self._burst_started_s + cycles / frequency - time.monotonic()
        if left_s <= 0:
            self._state = TriggerState.CONFIGURED
            return self._status(
                frequency,
                f"burst of {cycles} pulses ended by the host clock; output idles low; {counting}",
            )
        return self._status(
            frequency,
            f"burst of {cycles} pulses at {frequency:g} Hz, about {left_s:.1f} s left; {counting}",
        )

    @_one_at_a_time
    def close(self) -> None:
        """Release the port; whatever the output does, it goes on doing."""
        if self._state is not TriggerState.CLOSED:
            self._link.close()
            self._state = TriggerState.CLOSED

    # --- helpers ---------------------------------------------------------------------

    def _status(self, rate_hz: float | None, detail: str) -> TriggerStatus:
        return TriggerStatus(
            state=self._state,
            rate_hz=rate_hz,
            pulses_requested=self._pulses_requested,
            pulses_emitted=None,
            counts_pulses=False,
            errors=self._errors.entries(),
            detail=detail,
        )

    def _require(self, verb: str) -> None:
        """Raise unless ``verb`` is legal in the present state (naming it)."""
        if self._state is TriggerState.CLOSED:
            raise TriggerError(f"{self.port}: cannot {verb}: this 33120A session is closed")
        TRANSITIONS.check(verb, self._state, f"{self.port}: 33120A")

    def _number(self, text: str, command: str) -> float:
        try:
            return parse_number(text)
        except ValueError:
            raise TriggerProtocolError(
                f"{self.port}: reply to {command!r} does not parse: {text!r} (expected a number)"
            ) from None

    def _read_errors(self) -> list[ScpiError]:
        """Drain the error queue (it holds at most 20)."""
        errors: list[ScpiError] = []
        for _ in range(ERROR_QUEUE_DEPTH + 1):
            reply = self._link.query("SYST:ERR?", expected=_ERROR_ENTRY)
            try:
                entry = parse_error_entry(reply)
            except ValueError:
                raise TriggerProtocolError(
                    f"{self.port}: reply to 'SYST:ERR?' does not parse: {reply!r} (expected {_ERROR_ENTRY})"
                ) from None
            if not entry.is_error:
                return errors
            errors.append(entry)
        raise TriggerProtocolError(
            f"{self.port}: the 33120A error queue did not empty after {ERROR_QUEUE_DEPTH + 1} reads"
        )

    def _send(self, command: str) -> None:
        """One configuration step, then the error queue: a refusal raises, naming the command."""
        self._link.write(command)
        errors = self._read_errors()
        if errors:
            self._errors.replace([str(e) for e in errors])
            raise TriggerConfigurationError(
                f"{self.port}: the 33120A refused {command!r}: {'; '.join(self._errors.entries())}"
            )

    @contextlib.contextmanager
    def _stopped_on_failure(self) -> Iterator[None]:
        """On any failure, force the output to 0 V DC and leave the generator in FAULT."""
        try:
            yield
        except TriggerError as exc:
            self._state = TriggerState.FAULT
            self._pulses_requested = None
            self._burst_started_s = None
            outcome = self._force_stop()
            raise type(exc)(f"{exc}; {outcome}") from exc

    def _force_stop(self) -> str:
        try:
            self._link.write(STOP_COMMAND)
            leftover = self._read_errors()
        except TriggerError as exc:
            log.error("%s: could not confirm the 33120A output is stopped: %s", self.port, exc)
            return f"the output could NOT be confirmed stopped ({exc})"
        if leftover:
            return f"output forced to 0 V DC (further errors: {'; '.join(map(str, leftover))})"
        return "output forced to 0 V DC"
