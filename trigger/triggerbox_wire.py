"""Framing of the trigger-box serial protocol (docs/triggerbox-protocol.md): pure functions.

A frame on the wire is ``COBS(header | payload | crc16) 0x00``. The header is four bytes:
protocol version, message type, sequence number, payload length. The CRC is
CRC-16/CCITT-FALSE over header and payload, sent little-endian like every other field.
COBS removes every zero byte from the encoded frame, so 0x00 marks frame ends and a
receiver that joins mid-stream resynchronises at the next delimiter.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

PROTOCOL_VERSION = 1
HEADER = struct.Struct("<BBBB")  # version, type, sequence, payload length
CRC = struct.Struct("<H")
MAX_PAYLOAD = 48
MAX_FRAME = HEADER.size + MAX_PAYLOAD + CRC.size  # before COBS
MAX_ENCODED = MAX_FRAME + MAX_FRAME // 254 + 1  # COBS adds one byte per 254, plus one
DELIMITER = b"\x00"


class MessageType(enum.IntEnum):
    """Message types: host commands 0x01-0x3F, replies 0x80-0x81, box events 0xC0-0xFF."""

    IDENTIFY = 0x01
    SET_RATE = 0x02
    ARM = 0x03
    START = 0x04
    STOP = 0x05
    STATUS = 0x06
    WATCHDOG = 0x07
    HEARTBEAT = 0x08
    SYNC_CODE = 0x09
    ACK = 0x80
    NAK = 0x81
    EVENT_BOOT = 0xC0
    EVENT_INPUT = 0xC1
    EVENT_BURST_COMPLETE = 0xC2
    EVENT_WATCHDOG = 0xC3

    @property
    def is_command(self) -> bool:
        return self < 0x40

    @property
    def is_event(self) -> bool:
        return self >= 0xC0


class ErrorCode(enum.IntEnum):
    """The code a NAK carries (after the type of the refused command)."""

    BAD_LENGTH = 1  # payload shorter than the command needs
    UNKNOWN_TYPE = 2
    BAD_STATE = 3  # e.g. START before ARM, SET_RATE while running
    OUT_OF_RANGE = 4  # a rate, duty, burst length or timeout the box cannot do
    BAD_VERSION = 5  # header version the firmware does not speak

    def describe(self) -> str:
        return _ERROR_TEXT[self]


_ERROR_TEXT = {
    ErrorCode.BAD_LENGTH: "payload too short for the command",
    ErrorCode.UNKNOWN_TYPE: "unknown command type",
    ErrorCode.BAD_STATE: "command not allowed in the box's present state",
    ErrorCode.OUT_OF_RANGE: "value out of the box's range",
    ErrorCode.BAD_VERSION: "protocol version not supported by the firmware",
}


class WireError(ValueError):
    """A frame that does not decode: bad COBS, short, wrong length, bad CRC."""


class CrcMismatch(WireError):
    """The frame decoded but its CRC does not match its contents."""


@dataclass(frozen=True)
class Frame:
    """One decoded message. ``type`` stays an int so that unknown types can be reported."""

    type: int
    seq: int
    payload: bytes = b""
    version: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        if not 0 <= self.seq <= 0xFF:
            raise ValueError(f"frame sequence number must be within 0..255, got {self.seq!r}")
        if len(self.payload) > MAX_PAYLOAD:
            raise ValueError(
                f"frame payload must be at most {MAX_PAYLOAD} bytes, got {len(self.payload)}"
            )

    def type_name(self) -> str:
        try:
            return MessageType(self.type).name
        except ValueError:
            return f"0x{self.type:02X}"


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    Check value: ``crc16_ccitt_false(b"123456789") == 0x29B1``. The firmware computes
    the same with avr-libc's ``_crc_xmodem_update`` started at 0xFFFF.
    """
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no zero byte (delimiter not added)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
            continue
        block.append(byte)
        if len(block) == 254:  # a full block: code 0xFF, no implied zero after it
            out.append(0xFF)
            out += block
            block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Inverse of ``cobs_encode``; WireError on a zero byte or a code running past the end."""
    out = bytearray()
    index = 0
    while index < len(encoded):
        code = encoded[index]
        if code == 0:
            raise WireError(f"COBS data holds a zero byte at offset {index}")
        end = index + code
        if end > len(encoded):
            raise WireError(
                f"COBS code {code} at offset {index} runs past the end of {len(encoded)} bytes"
            )
        block = encoded[index + 1 : end]
        if 0 in block:
            raise WireError(f"COBS data holds a zero byte after offset {index}")
        out += block
        index = end
        if code != 0xFF and index < len(encoded):
            out.append(0)
    return bytes(out)


def encode_frame(frame: Frame) -> bytes:
    """The bytes to send: COBS-encoded header, payload and CRC, then the 0x00 delimiter."""
    body = HEADER.pack(frame.version, frame.type, frame.seq, len(frame.payload)) + frame.payload
    return cobs_encode(body + CRC.pack(crc16_ccitt_false(body))) + DELIMITER


def decode_frame(encoded: bytes) -> Frame:
    """One frame from the bytes between two delimiters (delimiter excluded)."""
    if len(encoded) > MAX_ENCODED:
        raise WireError(f"frame of {len(encoded)} bytes exceeds the maximum of {MAX_ENCODED}")
    raw = cobs_decode(encoded)
    if len(raw) < HEADER.size + CRC.size:
        raise WireError(
            f"frame of {len(raw)} bytes is shorter than header and CRC "
            f"({HEADER.size + CRC.size} bytes)"
        )
    body, (crc_sent,) = raw[: -CRC.size], CRC.unpack(raw[-CRC.size :])
    crc_computed = crc16_ccitt_false(body)
    if crc_sent != crc_computed:
        raise CrcMismatch(
            f"frame CRC 0x{crc_sent:04X} does not match its contents (computed 0x{crc_computed:04X})"
        )
    version, msg_type, seq, length = HEADER.unpack(body[: HEADER.size])
    payload = body[HEADER.size :]
    if length != len(payload):
        raise WireError(
            f"frame header announces {length} payload bytes, the frame holds {len(payload)}"
        )
    if length > MAX_PAYLOAD:
        raise WireError(f"frame payload of {length} bytes exceeds the maximum of {MAX_PAYLOAD}")
    return Frame(type=msg_type, seq=seq, payload=payload, version=version)


class FrameSplitter:
    """Cuts a byte stream at 0x00 delimiters; keeps a partial frame for the next ``feed``.

    An over-long run without a delimiter (line noise, a baud-rate mismatch) is discarded
    up to the next delimiter and counted in ``overflows`` rather than buffered forever.
    """

    def __init__(self, max_encoded: int = MAX_ENCODED) -> None:
        self._max = max_encoded
        self._pending = bytearray()
        self._overflowing = False
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Complete encoded frames (without delimiter) found so far; empty runs are skipped."""
        frames: list[bytes] = []
        for chunk_end, part in _split_keep_last(data):
            if self._overflowing:
                if chunk_end:
                    self._overflowing = False
                continue
            self._pending += part
            if len(self._pending) > self._max:
                self.overflows += 1
                self._pending.clear()
                self._overflowing = not chunk_end
                continue
            if chunk_end:
                if self._pending:
                    frames.append(bytes(self._pending))
                self._pending.clear()
        return frames


def _split_keep_last(data: bytes) -> list[tuple[bool, bytes]]:
    """``data`` split at zeros: (ended_by_delimiter, part) pairs, the last one open."""
    parts = data.split(DELIMITER)
    return [(True, part) for part in parts[:-1]] + [(False, parts[-1])]
