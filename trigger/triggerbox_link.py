"""The trigger box's serial link: framed requests with acknowledgements, events apart.

One reader thread owns the receive side. Replies (ACK/NAK) go to the one request in
flight, matched by sequence number; unsolicited events go to ``on_event`` (called on the
reader thread). Every failure is a ``TriggerError`` that names the port and what was
expected.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

import serial

from trigger.protocol import (
    TriggerConfigurationError,
    TriggerError,
    TriggerProtocolError,
    TriggerTimeout,
)
from trigger.rate_limited_log import RateLimitedLog
from trigger.triggerbox_messages import EVENT_TYPES, BoxEvent, Nak
from trigger.triggerbox_wire import (
    DELIMITER,
    ErrorCode,
    Frame,
    FrameSplitter,
    MessageType,
    WireError,
    decode_frame,
    encode_frame,
)

log = logging.getLogger(__name__)

_READ_POLL_S = 0.02  # the longest one serial read blocks, so close() is prompt


@dataclass
class _Pending:
    command: MessageType
    seq: int
    reply: Frame | None = None
    bad_frame: str | None = None  # a frame that failed to decode while this waited


class TriggerBoxLink:
    """Framed request/reply over pyserial, with a reader thread for replies and events."""

    def __init__(
        self,
        port: str,
        *,
        baudrate: int,
        on_event: Callable[[int, BoxEvent], None],
    ) -> None:
        self.port = port
        self._on_event = on_event
        self._warnings = RateLimitedLog(log)  # a flooding port must not flood the log
        try:
            # serial_for_url: a device path, or socket://, rfc2217://, loop:// as docs/rig.md says
            self._serial = serial.serial_for_url(
                port, baudrate=baudrate, timeout=_READ_POLL_S, write_timeout=1.0, exclusive=True,
            )  # fmt: skip
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TriggerError(
                f"cannot open serial port {port!r} for the trigger box: {exc}"
            ) from exc
        self._splitter = FrameSplitter()
        self._request_lock = threading.Lock()  # one request in flight
        self._state = threading.Condition()
        self._pending: _Pending | None = None
        self._seq = 0
        self._lost: TriggerError | None = None
        self._closing = False
        self.bytes_received = 0
        self.bad_frames = 0
        self.valid_frames = 0
        self._reader = threading.Thread(
            target=self._read_loop, name=f"triggerbox {port}", daemon=True
        )
        try:
            self._write(DELIMITER, "a frame delimiter")  # ends a half-received frame on the box
        except TriggerError:
            self._serial.close()
            raise
        self._reader.start()

    def _write(self, data: bytes, what: str) -> None:
        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as exc:
            raise TriggerError(f"trigger box on {self.port}: cannot send {what}: {exc}") from exc

    @property
    def lost(self) -> TriggerError | None:
        """Why the connection ended, once it has."""
        return self._lost

    def request(self, command: MessageType, payload: bytes = b"", *, timeout_s: float) -> bytes:
        """Send one command and return its ACK's data (after the echoed type).

        A NAK raises TriggerConfigurationError (value out of range) or TriggerProtocolError;
        no reply within ``timeout_s`` raises TriggerTimeout, or TriggerProtocolError when a
        frame that failed its CRC (or COBS) came instead.
        """
        with self._request_lock:
            with self._state:
                self._raise_if_lost(command)
                self._seq = (self._seq + 1) & 0xFF
                pending = self._pending = _Pending(command, self._seq)
            self._write(encode_frame(Frame(command, pending.seq, payload)), command.name)
            with self._state:
                self._state.wait_for(
                    lambda: pending.reply is not None or self._lost is not None, timeout_s
                )
                self._pending = None
                reply = pending.reply
                if reply is None:
                    if self._lost is not None:
                        raise TriggerError(
                            f"{self._lost} while waiting for the reply to {command.name}"
                        )
                    if pending.bad_frame is not None:
                        raise TriggerProtocolError(
                            f"trigger box on {self.port}: the reply to {command.name} was "
                            f"garbled ({pending.bad_frame}); expected an ACK with sequence "
                            f"number {pending.seq}"
                        )
                    raise TriggerTimeout(
                        f"trigger box on {self.port}: no reply to {command.name} within "
                        f"{timeout_s:g} s"
                    )
        return self._acknowledged_data(command, reply)

    def _acknowledged_data(self, command: MessageType, reply: Frame) -> bytes:
        if reply.type == MessageType.NAK:
            nak = self._parse(Nak.unpack, reply.payload, command)
            try:
                code = ErrorCode(nak.code)
                reason = f"{code.name} ({code.describe()})"
            except ValueError:
                code, reason = None, f"error code {nak.code}"
            error = (
                TriggerConfigurationError
                if code is ErrorCode.OUT_OF_RANGE
                else TriggerProtocolError
            )
            raise error(f"trigger box on {self.port} refused {command.name}: {reason}")
        if not reply.payload or reply.payload[0] != command:
            echoed = f"0x{reply.payload[0]:02X}" if reply.payload else "nothing"
            raise TriggerProtocolError(
                f"trigger box on {self.port}: the ACK of {command.name} echoes {echoed}, "
                f"expected 0x{command:02X}"
            )
        return reply.payload[1:]

    def _parse(self, parse: Callable[[bytes], Nak], payload: bytes, command: MessageType) -> Nak:
        try:
            return parse(payload)
        except WireError as exc:
            raise TriggerProtocolError(
                f"trigger box on {self.port}: bad reply to {command.name}: {exc}"
            ) from exc

    def _raise_if_lost(self, command: MessageType) -> None:
        if self._lost is not None:
            raise TriggerError(f"{self._lost}; cannot send {command.name}")

    def close(self) -> None:
        """Stop the reader and release the port. Idempotent."""
        if self._closing:
            return
        self._closing = True
        self._reader.join()
        try:
            self._serial.close()
        except (serial.SerialException, OSError) as exc:  # the port may be gone already
            log.warning("closing trigger box port %s: %s", self.port, exc)

    def _read_loop(self) -> None:
        while not self._closing:
            try:
                data = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial reads a closed fd as None when the line hangs up
                if not self._closing:
                    self._connection_lost(exc)
                return
            self.bytes_received += len(data)
            for encoded in self._splitter.feed(data):
                self._dispatch(encoded)

    def _connection_lost(self, exc: BaseException) -> None:
        log.error("trigger box on %s: connection lost: %s", self.port, exc)
        with self._state:
            self._lost = TriggerError(f"trigger box on {self.port}: connection lost ({exc})")
            self._state.notify_all()

    def _dispatch(self, encoded: bytes) -> None:
        try:
            frame = decode_frame(encoded)
        except WireError as exc:
            self.bad_frames += 1
            self._warnings.warning("bad frame", "trigger box on %s: discarded a frame: %s", self.port, exc)
            with self._state:
                if self._pending is not None and self._pending.bad_frame is None:
                    self._pending.bad_frame = str(exc)
            return
        self.valid_frames += 1
        if frame.type in (MessageType.ACK, MessageType.NAK):
            with self._state:
                pending = self._pending
                if pending is not None and frame.seq == pending.seq:
                    pending.reply = frame
                    self._state.notify_all()
                    return
            self._warnings.warning(
                "unmatched reply", "trigger box on %s: %s with sequence number %d matches no request in flight",
                self.port, frame.type_name(), frame.seq,
            )  # fmt: skip
            return
        parse = EVENT_TYPES.get(frame.type)
        if parse is None:
            self._warnings.warning(
                "unknown type", "trigger box on %s: ignored message of unknown type %s",
                self.port, frame.type_name(),
            )  # fmt: skip
            return
        try:
            event = parse.unpack(frame.payload)
        except WireError as exc:
            self._warnings.warning("bad event", "trigger box on %s: bad %s: %s", self.port, frame.type_name(), exc)
            return
        self._on_event(frame.seq, event)
