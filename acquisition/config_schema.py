"""A small typed schema for TOML configuration tables: unknown keys and wrong types are errors.

A schema maps each allowed key to a :class:`Field` (its type, default and bounds);
:func:`parse_table` checks one table against it and returns plain, typed values.
:func:`dataclass_fields` derives the fields of a frozen settings dataclass from its type
hints and defaults, so that a settings class stays the single source of its keys. Every
error is a :class:`ConfigError` whose message starts with ``where`` (the file and the
table), then names the key, what it must be and what it was.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import pathlib
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any


class ConfigError(ValueError):
    """A configuration file is malformed; the message names the file, the table and the key."""


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


@dataclasses.dataclass(frozen=True)
class Field:
    """One allowed key.

    ``kind`` is ``str``, ``int``, ``float``, ``bool``, ``pathlib.Path`` or an ``enum.Enum``
    subclass (written as one of its values). ``gt``/``ge``/``lt``/``le`` bound numbers;
    ``check`` may raise ``ValueError`` with a short phrase saying what the value must be.
    """

    kind: type
    default: Any = REQUIRED
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    check: Callable[[Any], None] | None = None

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


def describe(value: object) -> str:
    """A TOML value as an error message shows it: ``the string 'x'``, ``a table``."""
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, int | float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _kind_phrase(kind: type) -> str:
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in kind)
    return {
        str: "a non-empty string",
        int: "an integer",
        float: "a number",
        bool: "true or false",
        pathlib.Path: "a path (a non-empty string)",
    }[kind]


def _convert(value: object, kind: type) -> Any:
    """``value`` as ``kind``, or None where it does not fit."""
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        for member in kind:
            if value == member.value:
                return member
        return None
    if kind is bool:
        return value if isinstance(value, bool) else None
    if isinstance(value, bool):  # bool is an int subclass: never a number here
        return None
    if kind is int:
        return value if isinstance(value, int) else None
    if kind is float:
        if isinstance(value, int | float) and math.isfinite(value):
            return float(value)
        return None
    if kind in (str, pathlib.Path):
        return kind(value) if isinstance(value, str) and value.strip() else None
    raise TypeError(f"Field kind {kind!r} is not supported")


def _hint(value: object, kind: type) -> str:
    """A 'did you mean' for enum values and a note for quoted/unquoted mix-ups."""
    if isinstance(kind, type) and issubclass(kind, enum.Enum) and isinstance(value, str):
        values = [str(m.value) for m in kind]
        by_lower = {v.lower(): v for v in values}
        close = by_lower.get(value.lower()) or next(iter(difflib.get_close_matches(value, values, n=1)), None)
        if close:
            return f" (did you mean {close!r}?)"
    if kind is str and isinstance(value, int | float) and not isinstance(value, bool):
        return " (write it in quotes)"
    return ""


def _check_bounds(key: str, value: float, field: Field) -> str | None:
    for bound, op, ok in (
        (field.gt, ">", lambda b: value > b),
        (field.ge, ">=", lambda b: value >= b),
        (field.lt, "<", lambda b: value < b),
        (field.le, "<=", lambda b: value <= b),
    ):
        if bound is not None and not ok(bound):
            return f"key {key!r} must be {op} {bound:g}, got {value!r}"
    return None


def parse_value(key: str, value: object, field: Field, where: str) -> Any:
    converted = _convert(value, field.kind)
    if converted is None:
        raise ConfigError(
            f"{where}: key {key!r} must be {_kind_phrase(field.kind)}, got {describe(value)}"
            f"{_hint(value, field.kind)}"
        )
    if isinstance(converted, int | float) and not isinstance(converted, bool):
        problem = _check_bounds(key, converted, field)
        if problem:
            raise ConfigError(f"{where}: {problem}")
    if field.check is not None:
        try:
            field.check(converted)
        except ValueError as exc:
            raise ConfigError(f"{where}: key {key!r} must be {exc}, got {describe(value)}") from None
    return converted


def unknown_key_error(key: str, known: Iterable[str], where: str) -> ConfigError:
    known = list(known)
    close = difflib.get_close_matches(key, known, n=1)
    hint = f"did you mean {close[0]!r}?" if close else f"expected one of {', '.join(known)}"
    return ConfigError(f"{where}: unknown key {key!r} ({hint})")


def require_table(value: object, where: str) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table, got {describe(value)}")
    return value


def parse_table(
    table: Mapping[str, Any],
    schema: Mapping[str, Field],
    where: str,
    *,
    inherited: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Typed values of every key in ``schema``.

    A key absent from ``table`` takes its value from ``inherited`` (already parsed, e.g.
    a ``[defaults]`` table), then from its field's default; a required key found in
    neither is an error. Keys of ``table`` absent from ``schema`` are errors.
    """
    for key in table:
        if key not in schema:
            raise unknown_key_error(key, schema, where)
    inherited = inherited or {}
    out: dict[str, Any] = {}
    for key, field in schema.items():
        if key in table:
            out[key] = parse_value(key, table[key], field, where)
        elif key in inherited:
            out[key] = inherited[key]
        elif field.required:
            raise ConfigError(f"{where}: missing key {key!r}")
        else:
            out[key] = field.default
    return out


def _field_kind(hint: Any) -> type:
    """``X`` from the type hint ``X`` or ``X | None`` (TOML has no null: None means absent)."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        kinds = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(kinds) != 1:
            raise TypeError(f"cannot derive a Field from the type hint {hint!r}")
        return kinds[0]
    return hint


def dataclass_fields(cls: type, *, exclude: Iterable[str] = ()) -> dict[str, Field]:
    """Fields of a dataclass's init arguments: kind from its type hints, default from its default.

    Bounds stay with the dataclass's own ``__post_init__`` checks.
    """
    hints = typing.get_type_hints(cls)
    skip = set(exclude)
    out: dict[str, Field] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip:
            continue
        default = REQUIRED if f.default is dataclasses.MISSING else f.default
        out[f.name] = Field(_field_kind(hints[f.name]), default)
    return out
