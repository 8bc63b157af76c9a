"""Writing TOML values and keys (the standard library reads TOML but does not write it).

Floats are written with ``repr``, the shortest text that parses back to the same double,
so a value written here and read with ``tomllib`` round-trips exactly.
"""

from __future__ import annotations

import datetime
import math
import re
from collections.abc import Mapping, Sequence

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
# Characters TOML basic strings must escape, besides the quote and backslash.
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def format_key(key: str) -> str:
    """A TOML key: bare where it may be, a quoted basic string otherwise."""
    if not isinstance(key, str) or not key:
        raise ValueError(f"TOML keys must be non-empty strings, got {key!r}")
    return key if _BARE_KEY.match(key) else format_string(key)


def format_string(text: str) -> str:
    out = []
    for ch in text:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def format_float(value: float) -> str:
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    # repr writes "3.0", "1e-05" or "1e+16": all TOML floats (exponents may have a sign
    # and leading zeros), never an integer.
    return repr(float(value))


def format_value(value: object, *, where: str = "value") -> str:
    """One TOML value (inline form); ``where`` names it in the error for an unsupported type."""
    if isinstance(value, bool):  # before int: bool is an int subclass
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format_float(value)
    if isinstance(value, str):
        return format_string(value)
    if isinstance(value, datetime.date | datetime.time):  # datetime is a date subclass
        return value.isoformat()
    if isinstance(value, Mapping):
        items = ", ".join(
            f"{format_key(k)} = {format_value(v, where=f'{where}.{k}')}" for k, v in value.items()
        )
        return "{" + items + "}" if items else "{}"
    if isinstance(value, Sequence) and not isinstance(value, bytes | bytearray):
        return "[" + ", ".join(format_value(v, where=f"{where}[{i}]") for i, v in enumerate(value)) + "]"
    raise ValueError(f"{where}: cannot write a value of type {type(value).__name__} to TOML")
