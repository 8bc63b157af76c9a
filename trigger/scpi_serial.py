"""An SCPI instrument on an RS-232 line: one command a line, replies read to a deadline.

Every failure becomes a ``TriggerError`` that names the port and what was expected, so
an operator sees "no reply to '*IDN?' within 2 s" rather than a pyserial traceback.
"""

from __future__ import annotations

import logging
import math
import termios
import time

import serial

from trigger.protocol import TriggerError, TriggerProtocolError, TriggerTimeout

log = logging.getLogger(__name__)

# termios.error is not an OSError: pyserial lets it through from tcflush on a hung-up line
_LINE_ERRORS = (serial.SerialException, OSError, termios.error)
_POLL_S = 0.02  # the longest a single serial read blocks while a deadline is pending
_MAX_REPLY_BYTES = 512
_FRAMING = {
    "none": (serial.EIGHTBITS, serial.PARITY_NONE),
    "even": (serial.SEVENBITS, serial.PARITY_EVEN),
    "odd": (serial.SEVENBITS, serial.PARITY_ODD),
}


class ScpiSerialLink:
    """Line-oriented SCPI over pyserial, with the port's name in every error."""

    def __init__(
        self,
        port: str,
        *,
        instrument: str,
        baudrate: int,
        parity: str,
        stopbits: int,
        timeout_s: float,
        allowed_baudrates: tuple[int, ...],
    ) -> None:
        """``port``: a device path or a pyserial URL (``socket://``, ``rfc2217://``, ``loop://``)."""
        if baudrate not in allowed_baudrates:
            raise ValueError(
                f"baud rate {baudrate!r} is not one the {instrument} offers; expected one of {', '.join(map(str, allowed_baudrates))}"
            )
        if parity not in _FRAMING:
            raise ValueError(
                f"parity {parity!r} is not one the {instrument} offers; expected one of {', '.join(_FRAMING)}"
            )
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not (
            math.isfinite(timeout_s) and timeout_s > 0
        ):
            raise ValueError(f"serial timeout_s must be a finite number of seconds > 0, got {timeout_s!r}")
        self.port = port
        self.instrument = instrument
        self.timeout_s = timeout_s
        bytesize, parity_flag = _FRAMING[parity]
        self.framing = f"{baudrate} baud, {bytesize} data bits, parity {parity}, {stopbits} stop bits"
        try:
            # pyserial raises DTR on open when dsrdtr is off: the instrument holds off
            # unless it sees DTR (on its DSR pin). Linux cannot flow-control on DSR, so each
            # command is followed by a query whose reply is the handshake that paces it.
            # (A pseudo-terminal has no modem lines; pyserial ignores that ENOTTY.)
            self._serial = serial.serial_for_url(
                port,
                baudrate=baudrate,
                bytesize=bytesize,
                parity=parity_flag,
                stopbits=stopbits,
                timeout=_POLL_S,
                write_timeout=timeout_s,
                dsrdtr=False,
                rtscts=False,
                xonxoff=False,
                exclusive=True,
            )
        except (*_LINE_ERRORS, ValueError) as exc:  # ValueError: a URL pyserial cannot parse
            raise TriggerError(
                f"cannot open serial port {port!r} for the {instrument}: {exc}"
            ) from exc

    def write(self, command: str) -> None:
        """Send one command line."""
        log.debug("%s <- %s", self.port, command)
        try:
            self._serial.write(command.encode("ascii") + b"\n")
            self._serial.flush()
        except serial.SerialTimeoutException as exc:
            raise TriggerTimeout(
                f"{self.port}: the {self.instrument} did not take {command!r} within {self.timeout_s:g} s (is DTR/DSR wired?)"
            ) from exc
        except _LINE_ERRORS as exc:
            raise TriggerError(
                f"{self.port}: sending {command!r} to the {self.instrument} failed: {exc}"
            ) from exc

    def query(self, command: str, expected: str) -> str:
        """Send ``command`` and return its reply line (without CR/LF).

        ``expected`` describes a good reply, for the error messages.
        """
        try:
            self._serial.reset_input_buffer()  # a late reply to an earlier query must not answer this one
        except _LINE_ERRORS as exc:
            raise TriggerError(
                f"{self.port}: the serial line to the {self.instrument} failed: {exc}"
            ) from exc
        self.write(command)
        raw = self._read_line(command, expected)
        try:
            reply = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise TriggerProtocolError(
                f"{self.port}: reply to {command!r} does not parse: {raw!r} (expected {expected}; check the {self.instrument} is set to {self.framing})"
            ) from None
        if not reply.isprintable():
            raise TriggerProtocolError(
                f"{self.port}: reply to {command!r} does not parse: {raw!r} (expected {expected})"
            )
        log.debug("%s -> %s", self.port, reply)
        return reply

    def _read_line(self, command: str, expected: str) -> bytes:
        deadline = time.monotonic() + self.timeout_s
        buffer = bytearray()
        while True:
            try:
                chunk = self._serial.read(max(1, self._serial.in_waiting))
            except _LINE_ERRORS as exc:
                raise TriggerError(
                    f"{self.port}: reading the reply to {command!r} from the {self.instrument} failed: {exc}"
                ) from exc
            buffer += chunk
            end = buffer.find(b"\n")
            if end >= 0:
                return bytes(buffer[:end])
            if len(buffer) > _MAX_REPLY_BYTES:
                raise TriggerProtocolError(
                    f"{self.port}: reply to {command!r} does not parse: {bytes(buffer[:64])!r}… runs past {_MAX_REPLY_BYTES} bytes without a line end (expected {expected})"
                )
            if time.monotonic() >= deadline:
                got = f"; got only {bytes(buffer)!r}" if buffer else ""
                raise TriggerTimeout(
                    f"{self.port}: no reply to {command!r} within {self.timeout_s:g} s (expected {expected}{got}); "
                    f"is the {self.instrument} on, connected, and set to {self.framing}?"
                )

    def close(self) -> None:
        self._serial.close()
