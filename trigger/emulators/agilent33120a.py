"""An emulated Agilent (HP) 33120A: the SCPI subset the driver uses, on a real pty.

It keeps the instrument's state (function, frequency, amplitude/offset at the selected
output termination, square duty cycle, burst settings, trigger source), an SCPI error
queue of 20 entries, and "pulses" on a ``PulseTrain``: one rising edge per period
whenever a periodic waveform crosses the TTL thresholds at a high-impedance input —
so a driver that forgets ``OUTP:LOAD INF`` sees twice its levels, as a camera would.
A triggered burst (``BM:SOUR EXT``, ``TRIG:SOUR BUS``, ``*TRG``) idles at its start
phase; the square wave is high over phases [0°, duty·360°).

Faults on request: mute replies, garbled replies, an error pushed into the queue (or
raised by a chosen command), a dropped connection, another instrument's identity. A
client at another baud rate gets garbled replies (a pty keeps the rate a client sets,
but not its parity or data bits, so framing mismatches cannot be emulated).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from types import TracebackType

from trigger.emulators.agilent33120a_output import OutputLine
from trigger.emulators.agilent33120a_state import (
    HIGH_Z_LOAD,
    MAX_BURST_CYCLES,
    MAX_FREQUENCY_HZ,
    MIN_FREQUENCY_HZ,
    PERIODIC,
    SHAPE_NAMES,
    OutputSnapshot,
    Shape,
    WaveformState,
)
from trigger.emulators.pty_port import LineAssembler, PtyServer
from trigger.emulators.scpi_instrument import (
    DATA_OUT_OF_RANGE,
    ILLEGAL_PARAMETER,
    SETTINGS_CONFLICT,
    SYNTAX_ERROR,
    TRIGGER_IGNORED,
    UNDEFINED_HEADER,
    ErrorQueue,
    Refused,
    choice_argument,
    garble,
    is_number,
    number_argument,
)
from trigger.observe import PulseListener, Subscription
from trigger.scpi import ScpiError, header_matches

log = logging.getLogger(__name__)

IDENTITY_33120A = "HEWLETT-PACKARD,33120A,0,7.0-5.0-1.0"


class Agilent33120AEmulator:
    """Serves the emulated instrument on ``self.port`` until ``close``."""

    def __init__(self, *, identity: str = IDENTITY_33120A, baud: int = 9600) -> None:
        self.identity = identity
        self.baud = baud  # the front-panel setting; a client at another rate reads garbage
        self._lock = threading.RLock()
        self._state = WaveformState()
        self._errors = ErrorQueue()
        self._failing: dict[str, ScpiError] = {}
        self._commands: list[str] = []
        self.remote = False
        self.garble_replies = False
        self._handlers: list[tuple[str, Callable[[str], str | None]]] = self._command_table()
        self.output_line = OutputLine()
        self.pulses = self.output_line.pulses
        try:
            self._server = PtyServer(
                LineAssembler(self._answer, encoding="latin-1"), name="33120A emulator"
            )
        except BaseException:
            self.output_line.close()
            raise
        self.port: str = self._server.port

    # --- what tests and benchmarks observe -------------------------------------------

    def output(self) -> OutputSnapshot:
        with self._lock:
            s = self._state
            high, low = self._state.levels_at_input
            return OutputSnapshot(
                shape=s.shape,
                frequency_hz=s.frequency_hz,
                high_v=high,
                low_v=low,
                duty_cycle_pct=s.duty_cycle_pct,
                high_z_load=s.high_z_load,
                burst_enabled=s.burst_enabled,
                burst_cycles=s.burst_cycles,
                pulsing=self.pulses.running,
            )

    def commands(self) -> list[str]:
        """Every line received, in order."""
        with self._lock:
            return list(self._commands)

    @property
    def rising_edges(self) -> int:
        """Every rising edge a camera input saw since the emulator started (stray ones too)."""
        return self.output_line.rising_edges

    def subscribe(self, listener: PulseListener) -> Subscription:
        """Hear every pulse on the output line (a ``Pulse``, on the pulse thread)."""
        return self.pulses.subscribe(listener)

    def pending_errors(self) -> list[ScpiError]:
        with self._lock:
            return self._errors.entries()

    # --- faults ----------------------------------------------------------------------

    def inject_error(self, error: ScpiError) -> None:
        """Push an entry into the error queue, as an instrument fault would."""
        with self._lock:
            self._push(error)

    def fail_command(self, pattern: str, error: ScpiError) -> None:
        """From now on, refuse commands matching ``pattern`` (e.g. ``"*TRG"``) with ``error``."""
        with self._lock:
            self._failing[pattern] = error

    def go_silent(self, silent: bool = True, *, still_executes: bool = True) -> None:
        self._server.go_silent(silent, still_executes=still_executes)

    def drop_connection(self) -> None:
        """Hang up the line; the pulse output stays as it was (the cable is what broke)."""
        self._server.drop_connection()

    # --- lifecycle -------------------------------------------------------------------

    def close(self) -> None:
        self._server.close()
        self.output_line.close()

    def __enter__(self) -> Agilent33120AEmulator:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- the instrument --------------------------------------------------------------

    def _answer(self, line: str) -> str | None:
        if self._server.line_settings().baud != self.baud:
            # A rate mismatch: the UART sees garbage. (Linux forces a pty to 8 bits without
            # parity, so framing cannot be checked; stop bits do not matter to a receiver.)
            return garble("line noise")
        log.debug("33120A emulator %s <- %s", self.port, line)
        with self._lock:
            self._commands.append(line)
            replies = []
            for segment in (seg for seg in line.split(";") if seg.strip()):
                reply = self._execute(segment)
                self.output_line.update(self._state)  # each command takes effect in turn
                if reply is not None:
                    replies.append(reply)
        if not replies:
            return None
        joined = ";".join(replies)
        return garble(joined) if self.garble_replies else joined

    def _execute(self, segment: str) -> str | None:
        header, _, argument = segment.strip().partition(" ")
        for pattern, error in self._failing.items():
            if header_matches(pattern, header):
                self._push(error)
                return None
        for pattern, handler in self._handlers:
            if header_matches(pattern, header):
                try:
                    return handler(argument.strip())
                except Refused as refused:
                    self._push(refused.error)
                    return None
        self._push(UNDEFINED_HEADER)
        return None

    def _push(self, error: ScpiError) -> None:
        self._errors.push(error)

    def _command_table(self) -> list[tuple[str, Callable[[str], str | None]]]:
        s = self
        return [
            ("*IDN?", lambda a: s.identity),
            ("*RST", s._reset),
            ("*CLS", lambda a: s._errors.clear()),
            ("*OPC?", lambda a: "1"),
            ("*TRG", s._bus_trigger),
            ("SYSTem:ERRor?", lambda a: str(s._errors.pop())),
            ("SYSTem:REMote", lambda a: s._set_remote(True)),
            ("SYSTem:LOCal", lambda a: s._set_remote(False)),
            ("SYSTem:VERSion?", lambda a: "1993.0"),
            ("APPLy:SQUare", lambda a: s._apply(Shape.SQU, a)),
            ("APPLy:SINusoid", lambda a: s._apply(Shape.SIN, a)),
            ("APPLy:DC", lambda a: s._apply(Shape.DC, a)),
            ("APPLy?", lambda a: s._apply_query()),
            ("[SOURce:]FUNCtion:SHAPe", s._set_shape),
            ("[SOURce:]FUNCtion:SHAPe?", lambda a: s._state.shape.value),
            (
                "[SOURce:]FREQuency",
                lambda a: s._set_frequency(
                    number_argument(a, MIN_FREQUENCY_HZ, MAX_FREQUENCY_HZ, 1000.0)
                ),
            ),
            ("[SOURce:]FREQuency?", lambda a: f"{s._state.frequency_hz:+.14E}"),
            (
                "[SOURce:]VOLTage",
                lambda a: s._set_levels(
                    number_argument(a, *s._state.amplitude_range, 0.1), s._state.offset_v
                ),
            ),
            ("[SOURce:]VOLTage?", lambda a: f"{s._state.amplitude_vpp:+.6E}"),
            (
                "[SOURce:]VOLTage:OFFSet",
                lambda a: s._set_levels(
                    s._state.amplitude_vpp, number_argument(a, -s._state.max_v, s._state.max_v, 0.0)
                ),
            ),
            ("[SOURce:]VOLTage:OFFSet?", lambda a: f"{s._state.offset_v:+.6E}"),
            ("[SOURce:]PULSe:DCYCle", s._set_duty_cycle),
            ("[SOURce:]PULSe:DCYCle?", lambda a: f"{s._state.duty_cycle_pct:+.6E}"),
            ("OUTPut:LOAD", s._set_load),
            ("OUTPut:LOAD?", lambda a: f"{HIGH_Z_LOAD if s._state.high_z_load else 50.0:+.6E}"),
            (
                "[SOURce:]BM:NCYCles",
                lambda a: s._set_state(
                    burst_cycles=int(number_argument(a, 1, MAX_BURST_CYCLES, 1, integer=True))
                ),
            ),
            ("[SOURce:]BM:NCYCles?", lambda a: f"{float(s._state.burst_cycles):+.6E}"),
            (
                "[SOURce:]BM:PHASe",
                lambda a: s._set_state(burst_phase_deg=number_argument(a, -360.0, 360.0, 0.0)),
            ),
            ("[SOURce:]BM:PHASe?", lambda a: f"{s._state.burst_phase_deg:+.6E}"),
            (
                "[SOURce:]BM:INTernal:RATE",
                lambda a: s._set_state(burst_rate_hz=number_argument(a, 0.01, 50e3, 100.0)),
            ),
            (
                "[SOURce:]BM:SOURce",
                lambda a: s._set_state(burst_source=choice_argument(a, ("INTernal", "EXTernal"))),
            ),
            ("[SOURce:]BM:SOURce?", lambda a: s._state.burst_source),
            ("[SOURce:]BM:STATe", s._set_burst),
            ("[SOURce:]BM:STATe?", lambda a: "1" if s._state.burst_enabled else "0"),
            (
                "TRIGger:SOURce",
                lambda a: s._set_state(
                    trigger_source=choice_argument(a, ("IMMediate", "EXTernal", "BUS"))
                ),
            ),
            ("TRIGger:SOURce?", lambda a: s._state.trigger_source),
        ]

    def _set_remote(self, remote: bool) -> None:
        self.remote = remote

    def _reset(self, argument: str) -> None:
        self._state = WaveformState()

    def _set_state(self, **changes: object) -> None:
        self._state = dataclasses.replace(self._state, **changes)

    def _set_levels(self, amplitude_vpp: float, offset_v: float) -> None:
        if abs(offset_v) + amplitude_vpp / 2 > self._state.max_v + 1e-9:
            raise Refused(SETTINGS_CONFLICT)
        self._set_state(amplitude_vpp=amplitude_vpp, offset_v=offset_v)

    def _set_frequency(self, frequency_hz: float) -> None:
        if frequency_hz > 5e6 and not 40.0 <= self._state.duty_cycle_pct <= 60.0:
            raise Refused(SETTINGS_CONFLICT)
        self._set_state(frequency_hz=frequency_hz)

    def _set_duty_cycle(self, argument: str) -> None:
        low, high = (40.0, 60.0) if self._state.frequency_hz > 5e6 else (20.0, 80.0)
        self._set_state(duty_cycle_pct=number_argument(argument, low, high, 50.0))

    def _set_load(self, argument: str) -> None:
        word = argument.upper()
        if word in ("INF", "INFINITY", "MAX", "MAXIMUM"):
            high_z = True
        elif word in ("MIN", "MINIMUM", "DEF", "DEFAULT") or (
            word and is_number(word) and float(word) == 50.0
        ):
            high_z = False
        else:
            raise Refused(DATA_OUT_OF_RANGE if is_number(word) else ILLEGAL_PARAMETER)
        if high_z != self._state.high_z_load:
            # The output stays as it is; its programmed values are restated for the new load.
            scale = 2.0 if high_z else 0.5
            self._set_state(
                high_z_load=high_z,
                amplitude_vpp=self._state.amplitude_vpp * scale,
                offset_v=self._state.offset_v * scale,
            )

    def _set_shape(self, argument: str) -> None:
        shape = SHAPE_NAMES.get(argument.upper())
        if shape is None:
            raise Refused(ILLEGAL_PARAMETER)
        if self._state.burst_enabled and shape not in PERIODIC:
            raise Refused(SETTINGS_CONFLICT)
        self._set_state(shape=shape)

    def _set_burst(self, argument: str) -> None:
        on = choice_argument(argument, ("ON", "OFF", "1", "0")) in ("ON", "1")
        if on and self._state.shape not in PERIODIC:
            raise Refused(SETTINGS_CONFLICT)
        self._set_state(burst_enabled=on)

    def _apply(self, shape: Shape, argument: str) -> None:
        fields = [f.strip() for f in argument.split(",")] if argument else []
        if len(fields) > 3:
            raise Refused(SYNTAX_ERROR)
        fields += ["DEF"] * (3 - len(fields))
        previous_shape = self._state.shape
        self._set_state(
            shape=shape, burst_enabled=False, trigger_source="IMM"
        )  # APPLy ends any burst
        try:
            if shape is not Shape.DC:
                self._set_frequency(
                    number_argument(fields[0], MIN_FREQUENCY_HZ, MAX_FREQUENCY_HZ, 1000.0)
                )
                amplitude = number_argument(fields[1], *self._state.amplitude_range, 0.1)
            else:
                amplitude = self._state.amplitude_vpp
            offset = number_argument(fields[2], -self._state.max_v, self._state.max_v, 0.0)
            if shape is Shape.DC:
                self._set_state(offset_v=offset)
            else:
                self._set_levels(amplitude, offset)
        except Refused:
            self._set_state(shape=previous_shape)
            raise

    def _apply_query(self) -> str:
        s = self._state
        return f'"{s.shape.value} {s.frequency_hz:+.12E},{s.amplitude_vpp:+.6E},{s.offset_v:+.6E}"'

    def _bus_trigger(self, argument: str) -> None:
        s = self._state
        if not (s.burst_enabled and s.burst_source == "EXT" and s.trigger_source == "BUS"):
            raise Refused(TRIGGER_IGNORED)
        if self._state.burst_too_long:
            raise Refused(SETTINGS_CONFLICT)
        self.output_line.fire_burst(s)
