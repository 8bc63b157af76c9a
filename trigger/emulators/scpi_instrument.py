"""Pieces of an emulated SCPI instrument: its error queue and argument parsing.

A command handler raises ``Refused(error)`` for a command the instrument does not
execute; the dispatcher puts the error into the queue, as a real instrument does.
"""

from __future__ import annotations

from collections import deque

from trigger.scpi import NO_ERROR, ScpiError, header_matches, parse_number

ERROR_QUEUE_DEPTH = 20

# SCPI errors the 33120A reports
SYNTAX_ERROR = ScpiError(-102, "Syntax error")
DATA_TYPE_ERROR = ScpiError(-104, "Data type error")
UNDEFINED_HEADER = ScpiError(-113, "Undefined header")
TRIGGER_IGNORED = ScpiError(-211, "Trigger ignored")
SETTINGS_CONFLICT = ScpiError(-221, "Settings conflict")
DATA_OUT_OF_RANGE = ScpiError(-222, "Data out of range")
ILLEGAL_PARAMETER = ScpiError(-224, "Illegal parameter value")
QUEUE_OVERFLOW = ScpiError(-350, "Queue overflow")
MISSING_PARAMETER = ScpiError(-109, "Missing parameter")


class ErrorQueue:
    """First in, first out; when full, the last slot holds -350 and newer errors are lost."""

    def __init__(self, depth: int = ERROR_QUEUE_DEPTH) -> None:
        self._depth = depth
        self._entries: deque[ScpiError] = deque()

    def push(self, error: ScpiError) -> None:
        if len(self._entries) >= self._depth - 1:
            if len(self._entries) == self._depth - 1:
                self._entries.append(QUEUE_OVERFLOW)
            return
        self._entries.append(error)

    def pop(self) -> ScpiError:
        """The oldest entry, or ``+0,"No error"`` when empty (what SYST:ERR? answers)."""
        return self._entries.popleft() if self._entries else NO_ERROR

    def clear(self) -> None:
        self._entries.clear()

    def entries(self) -> list[ScpiError]:
        return list(self._entries)


class Refused(Exception):
    """A command the instrument does not execute; its error goes into the queue."""

    def __init__(self, error: ScpiError) -> None:
        super().__init__(str(error))
        self.error = error


_KEYWORDS = {
    "MIN": "min",
    "MINIMUM": "min",
    "MAX": "max",
    "MAXIMUM": "max",
    "DEF": "def",
    "DEFAULT": "def",
}


def is_number(text: str) -> bool:
    try:
        parse_number(text)
    except ValueError:
        return False
    return True


def number_argument(
    argument: str, low: float, high: float, default: float, *, integer: bool = False
) -> float:
    word = argument.strip().upper()
    keyword = _KEYWORDS.get(word)
    if keyword is not None:
        return {"min": low, "max": high, "def": default}[keyword]
    if not word:
        raise Refused(MISSING_PARAMETER)
    try:
        value = parse_number(word)
    except ValueError:
        raise Refused(DATA_TYPE_ERROR) from None
    if integer and value != int(value):
        raise Refused(DATA_TYPE_ERROR)
    if not low <= value <= high:
        raise Refused(DATA_OUT_OF_RANGE)
    return value


def choice_argument(argument: str, options: tuple[str, ...]) -> str:
    """Match a keyword argument in short or long form; returns the short form."""
    for option in options:
        if header_matches(option, argument.strip()):
            return "".join(ch for ch in option if not ch.islower())
    raise Refused(ILLEGAL_PARAMETER)


def garble(text: str) -> str:
    """What a reply looks like through a baud or parity mismatch: high-bit noise."""
    return "".join(chr(0x80 | (ord(ch) * 37 & 0x7F)) for ch in text)
