"""docs/protocol.md and global_server.protocol agree: version, types, fields."""

from __future__ import annotations

import dataclasses
import pathlib
import re

from global_server.protocol import MESSAGE_TYPES, PROTOCOL_VERSION, RECORD_TYPES
from global_server.protocol.codec import ENVELOPE_KEYS, field_types

SPEC = pathlib.Path(__file__).resolve().parent.parent / "docs" / "protocol.md"
HEADING = re.compile(r"^### (record )?`(\w+)`\s*$")
ROW = re.compile(r"^\| `(\w+)` \| ([^|]+?) \| (yes|no)[^|]*\|")


def _spec_tables(text: str) -> tuple[dict[str, dict[str, tuple[str, bool]]], dict[str, dict[str, tuple[str, bool]]]]:
    """(message type -> fields, record name -> fields); each field -> (type text, required)."""
    messages: dict[str, dict[str, tuple[str, bool]]] = {}
    records: dict[str, dict[str, tuple[str, bool]]] = {}
    current: dict[str, tuple[str, bool]] | None = None
    for line in text.splitlines():
        heading = HEADING.match(line)
        if heading:
            target = records if heading.group(1) else messages
            assert heading.group(2) not in target, f"{heading.group(2)} is specified twice"
            current = target[heading.group(2)] = {}
        elif line.startswith("## "):
            current = None
        elif current is not None and (row := ROW.match(line)):
            current[row.group(1)] = (row.group(2).strip(), row.group(3) == "yes")
    return messages, records


def _code_fields(cls: type) -> dict[str, tuple[str, bool]]:
    types = field_types(cls)
    return {
        f.name: (
            types[f.name],
            f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
        )
        for f in dataclasses.fields(cls)
    }


def test_the_spec_names_the_codes_protocol_version() -> None:
    found = re.findall(r"^Protocol version: \*\*(\d+\.\d+)\*\*$", SPEC.read_text(), re.MULTILINE)
    assert found == [PROTOCOL_VERSION]


def test_the_spec_lists_exactly_the_codes_message_types_and_fields() -> None:
    messages, _ = _spec_tables(SPEC.read_text())
    assert sorted(messages) == sorted(MESSAGE_TYPES)
    for kind, cls in MESSAGE_TYPES.items():
        assert messages[kind] == _code_fields(cls), f"message type {kind!r} differs"


def test_the_spec_lists_exactly_the_codes_records() -> None:
    _, records = _spec_tables(SPEC.read_text())
    assert sorted(records) == sorted(cls.__name__ for cls in RECORD_TYPES)
    for cls in RECORD_TYPES:
        assert records[cls.__name__] == _code_fields(cls), f"record {cls.__name__} differs"


def test_the_spec_lists_the_envelope_keys() -> None:
    text = SPEC.read_text()
    envelope = text[text.index("The envelope keys are") : text.index("Field types")]
    assert re.findall(r"^\| `(\w+)` \|", envelope, re.MULTILINE) == list(ENVELOPE_KEYS)


def test_the_parser_sees_a_drifted_field() -> None:
    text = SPEC.read_text().replace("| `session` | string | yes |", "| `session` | integer | yes |", 1)
    messages, _ = _spec_tables(text)
    assert any(messages[k] != _code_fields(c) for k, c in MESSAGE_TYPES.items())
