"""The typed-schema helper behind the rig file."""

from __future__ import annotations

import dataclasses
import enum
import pathlib
import re

import pytest

from acquisition.config_schema import REQUIRED, ConfigError, Field, dataclass_fields, parse_table


class Colour(enum.Enum):
    RED = "red"
    GREEN = "green"


SCHEMA = {
    "count": Field(int, 1, gt=0, lt=10),
    "ratio": Field(float, REQUIRED, ge=0.0, le=1.0),
    "colour": Field(Colour, Colour.RED),
    "on": Field(bool, False),
    "where": Field(pathlib.Path, None),
}


def test_parses_types_defaults_and_inherited_values() -> None:
    values = parse_table(
        {"ratio": 1, "on": True}, SCHEMA, "f.toml: [t]", inherited={"colour": Colour.GREEN}
    )
    assert values == {"count": 1, "ratio": 1.0, "colour": Colour.GREEN, "on": True, "where": None}
    assert isinstance(values["ratio"], float)
    assert parse_table({"ratio": 0.5, "where": "/a"}, SCHEMA, "w")["where"] == pathlib.Path("/a")


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, "missing key 'ratio'"),
        ({"ratio": 0.5, "count": 10}, "key 'count' must be < 10, got 10"),
        ({"ratio": 0.5, "count": 0}, "key 'count' must be > 0, got 0"),
        ({"ratio": 1.5}, "key 'ratio' must be <= 1, got 1.5"),
        ({"ratio": -0.5}, "key 'ratio' must be >= 0, got -0.5"),
        ({"ratio": float("nan")}, "key 'ratio' must be a number, got the number nan"),
        ({"ratio": 0.5, "on": 1}, "key 'on' must be true or false, got the number 1"),
        ({"ratio": 0.5, "count": True}, "key 'count' must be an integer, got the boolean true"),
        (
            {"ratio": 0.5, "colour": "Red"},
            "key 'colour' must be one of 'red', 'green', got the string 'Red' (did you mean 'red'?)",
        ),
        (
            {"ratio": 0.5, "where": ""},
            "key 'where' must be a path (a non-empty string), got the string ''",
        ),
        (
            {"ratio": 0.5, "where": ["a"]},
            "key 'where' must be a path (a non-empty string), got an array",
        ),
        ({"ratio": 0.5, "ration": 1}, "unknown key 'ration' (did you mean 'ratio'?)"),
        (
            {"ratio": 0.5, "zzz": 1},
            "unknown key 'zzz' (expected one of count, ratio, colour, on, where)",
        ),
    ],
)
def test_errors_name_where_and_the_key(table: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=f"^{re.escape('f.toml: [t]: ' + message)}$"):
        parse_table(table, SCHEMA, "f.toml: [t]")


def test_check_phrase_says_what_the_value_must_be() -> None:
    def even(value: int) -> None:
        if value % 2:
            raise ValueError("an even integer")

    with pytest.raises(
        ConfigError, match=r"^w: key 'n' must be an even integer, got the number 3$"
    ):
        parse_table({"n": 3}, {"n": Field(int, check=even)}, "w")


@dataclasses.dataclass(frozen=True)
class _Settings:
    size: int
    rate_hz: float = 30.0
    colour: Colour = Colour.RED
    limit: int | None = None
    derived: int = dataclasses.field(init=False, default=0)


def test_dataclass_fields_follow_type_hints_and_defaults() -> None:
    fields = dataclass_fields(_Settings, exclude=("colour",))
    assert fields == {"size": Field(int), "rate_hz": Field(float, 30.0), "limit": Field(int, None)}
    assert fields["size"].required and not fields["limit"].required


def test_dataclass_fields_refuse_ambiguous_unions() -> None:
    @dataclasses.dataclass
    class Odd:
        value: int | str = 0

    with pytest.raises(TypeError, match=r"^cannot derive a Field from the type hint int \| str$"):
        dataclass_fields(Odd)
