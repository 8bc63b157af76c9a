"""The little of SCPI that the 33120A driver and its emulator share.

Headers are matched the SCPI way: each mnemonic in its short form (the upper-case
letters of the pattern) or its long form, case-insensitive, with ``[OPTIONAL:]`` nodes.
Error-queue entries read ``-222,"Data out of range"``; ``+0,"No error"`` means empty.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

NO_ERROR_CODE = 0

_ERROR_ENTRY = re.compile(r'^([+-]?\d+),"([^"]*)"$')
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


@dataclass(frozen=True)
class ScpiError:
    """One entry of an instrument's error queue."""

    code: int
    message: str

    def __str__(self) -> str:
        return f'{self.code:+d},"{self.message}"'

    @property
    def is_error(self) -> bool:
        return self.code != NO_ERROR_CODE


NO_ERROR = ScpiError(NO_ERROR_CODE, "No error")


def parse_error_entry(text: str) -> ScpiError:
    """``'-222,"Data out of range"'`` → ScpiError(-222, ...); ValueError if it does not parse."""
    match = _ERROR_ENTRY.match(text.strip())
    if match is None:
        raise ValueError(
            f'not an SCPI error-queue entry (expected like -222,"Data out of range"): {text!r}'
        )
    return ScpiError(int(match.group(1)), match.group(2))


def _mnemonic_matches(pattern: str, word: str) -> bool:
    short = "".join(ch for ch in pattern if not ch.islower())
    return word.upper() in (short.upper(), pattern.upper())


def header_matches(pattern: str, header: str) -> bool:
    """Whether ``header`` (e.g. ``"freq"``, ``"SOUR:FREQ"``) names ``pattern`` (``"[SOURce:]FREQuency"``)."""
    query = pattern.endswith("?")
    if query != header.endswith("?"):
        return False
    pattern_nodes = re.findall(r"\[([^\]]+):\]|([^:\[\]]+)", pattern.rstrip("?"))
    words = [w for w in header.rstrip("?").lstrip(":").split(":")]
    return _match_nodes([(opt or req, bool(opt)) for opt, req in pattern_nodes], words)


def _match_nodes(nodes: list[tuple[str, bool]], words: list[str]) -> bool:
    if not nodes:
        return not words
    (mnemonic, optional), rest = nodes[0], nodes[1:]
    if words and _mnemonic_matches(mnemonic, words[0]) and _match_nodes(rest, words[1:]):
        return True
    return optional and _match_nodes(rest, words)


def parse_number(text: str) -> float:
    """An SCPI decimal (``5``, ``+3.0E+01``, ``.25``); ValueError naming the text otherwise."""
    stripped = text.strip()
    if not _NUMBER.match(stripped):
        raise ValueError(f"not an SCPI number: {text!r}")
    return float(stripped)


def format_number(value: float, digits: int = 10) -> str:
    """A number as a command argument: enough digits to round-trip the setting."""
    return f"{value:.{digits}g}"
