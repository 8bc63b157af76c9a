"""Faults the trigger-box emulator can be told to commit, one command at a time."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from trigger.triggerbox_wire import (
    CRC,
    DELIMITER,
    HEADER,
    ErrorCode,
    Frame,
    MessageType,
    cobs_encode,
    crc16_ccitt_false,
)


class Fault(enum.Enum):
    NO_REPLY = "no_reply"  # the command is carried out, its reply is lost
    GARBLED_REPLY = "garbled_reply"  # carried out, the reply's CRC is corrupt
    ERROR_REPLY = "error_reply"  # refused with a NAK
    DROP_CONNECTION = "drop_connection"  # hangs up instead of replying


@dataclass
class ArmedFault:
    fault: Fault
    on: MessageType | None  # None: whichever command comes next
    times: int
    code: ErrorCode  # the NAK's code, for ERROR_REPLY


class FaultPlan:
    """The faults still to commit, oldest first. Not thread-safe: the emulator locks."""

    def __init__(self) -> None:
        self._armed: list[ArmedFault] = []

    def add(self, fault: Fault, *, on: MessageType | None, times: int, code: ErrorCode) -> None:
        if times < 1:
            raise ValueError(f"fault times must be >= 1, got {times!r}")
        self._armed.append(ArmedFault(fault, on, times, code))

    def take(self, msg_type: int) -> ArmedFault | None:
        """The fault this command meets, if any (and one fewer left to commit)."""
        for armed in self._armed:
            if armed.on is None or armed.on == msg_type:
                armed.times -= 1
                if armed.times == 0:
                    self._armed.remove(armed)
                return armed
        return None


def garbled(frame: Frame) -> bytes:
    """The frame with its CRC inverted: it still decodes as COBS, then fails the CRC check."""
    body = HEADER.pack(frame.version, frame.type, frame.seq, len(frame.payload)) + frame.payload
    return cobs_encode(body + CRC.pack(crc16_ccitt_false(body) ^ 0xFFFF)) + DELIMITER
