"""Bytes <-> messages: ``encode(msg) -> bytes`` and ``decode(bytes) -> Message``.

On the wire a message is one msgpack map: the envelope keys ``protocol`` (the sender's
``PROTOCOL_VERSION``), ``type``, and optionally ``id`` (a request's number) and
``reply_to`` (the ``id`` a reply answers), then the message's fields. Decoding never
trusts the peer: the size is checked before unpacking, the unpacker's own limits follow
it, extension types are refused, every map key must be a string, and every field is
checked against its declared type (see ``messages``). Fields this side does not know are
ignored, so a newer minor version can add fields. Everything wrong raises
:class:`ProtocolError` with its :class:`ErrorCode` and a one-line message.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack

from global_server.protocol import compiled
from global_server.protocol.messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Error,
    ErrorCode,
    Message,
)

MAX_MESSAGE_BYTES = 4 * 1024 * 1024  # a 62-camera rig and calibration fit many times over
ENVELOPE_KEYS = ("protocol", "type", "id", "reply_to")
MAX_REQUEST_ID = 2**63 - 1


class ProtocolError(Exception):
    """A message that cannot be accepted; ``code`` says why, ``request_id`` is the ``id``
    of the offending request where it could be read (so the error reply can answer it)."""

    def __init__(self, code: ErrorCode, message: str, request_id: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.request_id = request_id


@dataclass(frozen=True)
class Envelope:
    """A decoded message with its correlation numbers."""

    message: Message
    id: int | None = None
    reply_to: int | None = None
    protocol: str = PROTOCOL_VERSION  # the sender's version


def parse_version(text: str) -> tuple[int, int]:
    """``"MAJOR.MINOR"`` -> (major, minor); ValueError naming the value otherwise."""
    major, dot, minor = text.partition(".")
    if not (dot and major.isdigit() and minor.isdigit()) or not major.isascii():
        raise ValueError(f"a protocol version must be 'MAJOR.MINOR', got {text!r}")
    return int(major), int(minor)


@functools.lru_cache(maxsize=64)  # every message carries its version: parse each one once
def compatible(version: str, ours: str = PROTOCOL_VERSION) -> bool:
    """Same major version: a minor version only adds optional fields and message types."""
    return parse_version(version)[0] == parse_version(ours)[0]


# -- encoding ------------------------------------------------------------------------------


_plain = compiled.plain  # the reference: dataclasses to maps, tuples to lists, enums to values


def encode(
    message: Message, *, id: int | None = None, reply_to: int | None = None
) -> bytes:
    """One message as bytes; checks it as a receiver would, so a bad field fails here."""
    cls = type(message)
    fast = _FAST_ENCODERS.get(cls)
    if fast is None:
        raise ProtocolError(
            ErrorCode.UNKNOWN_TYPE, f"cannot encode {cls.__name__}: not a protocol message"
        )
    kind = cls.TYPE
    envelope: dict[str, Any] = {"protocol": PROTOCOL_VERSION, "type": kind}
    if id is not None:
        envelope["id"] = id
        _request_id(envelope, "id")
    if reply_to is not None:
        envelope["reply_to"] = reply_to
        _request_id(envelope, "reply_to")
    try:
        body = fast(message)
    except compiled.Irregular:
        # Validate what we send with the receiver's own rules: a sender bug is caught at its
        # source, with the reference checker's message (the fast path only says "not plain").
        body = _plain(message)
        _decode_fields(cls, body, kind)
    envelope.update(body)
    try:
        data = msgpack.packb(envelope, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(ErrorCode.INVALID_FIELD, f"{kind}: cannot encode: {exc}") from None
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            ErrorCode.OVERSIZE,
            f"{kind}: {len(data)} bytes is over the {MAX_MESSAGE_BYTES}-byte limit",
        )
    return data


# -- decoding ------------------------------------------------------------------------------


def _refuse_ext(code: int, data: bytes) -> Any:
    raise ValueError(f"extension type {code} is not allowed")


def unpack(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> dict[str, Any]:
    """The raw map of a message, size- and type-limited; ProtocolError otherwise."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(ErrorCode.MALFORMED, f"a message must be bytes, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise ProtocolError(
            ErrorCode.OVERSIZE, f"message of {len(data)} bytes is over the {max_bytes}-byte limit"
        )
    try:
        document = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            ext_hook=_refuse_ext,
            max_ext_len=0,
            use_list=True,
        )
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        # ExtraData, FormatError, StackError are ValueErrors; invalid UTF-8 is a UnicodeDecodeError
        raise ProtocolError(ErrorCode.MALFORMED, f"not a msgpack message: {str(exc) or type(exc).__name__}") from None
    if not isinstance(document, dict):
        raise ProtocolError(
            ErrorCode.MALFORMED, f"a message must be a msgpack map, got {_describe(document)}"
        )
    for key in document:
        if not isinstance(key, str):
            raise ProtocolError(ErrorCode.MALFORMED, f"map keys must be strings, got {key!r}")
    return document


def _request_id(document: dict[str, Any], key: str) -> int | None:
    value = document.get(key)
    if value is None:
        return None
    if type(value) is not int or not 0 <= value <= MAX_REQUEST_ID:
        raise ProtocolError(
            ErrorCode.INVALID_FIELD,
            f"envelope field {key!r} must be an integer 0..{MAX_REQUEST_ID}, got {_describe(value)}",
        )
    return value


def decode_envelope(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Envelope:
    """A message with its ``id``/``reply_to``; :class:`ProtocolError` for anything wrong."""
    document = unpack(data, max_bytes)
    request_id: int | None = None
    try:
        request_id = _request_id(document, "id")
        reply_to = _request_id(document, "reply_to")
        version = document.get("protocol")
        if not isinstance(version, str):
            raise ProtocolError(
                ErrorCode.INVALID_FIELD,
                f"envelope field 'protocol' must be a version string such as {PROTOCOL_VERSION!r}, "
                f"got {_describe(version)}",
            )
        try:
            ok = compatible(version)
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_FIELD, f"envelope field 'protocol': {exc}") from None
        if not ok and document.get("type") != Error.TYPE:  # an error is readable by every version
            raise ProtocolError(
                ErrorCode.VERSION_MISMATCH,
                f"protocol version {version} is not compatible with this side's {PROTOCOL_VERSION}",
            )
        kind = document.get("type")
        if not isinstance(kind, str):
            raise ProtocolError(
                ErrorCode.INVALID_FIELD, f"envelope field 'type' must be a string, got {_describe(kind)}"
            )
        cls = MESSAGE_TYPES.get(kind)
        if cls is None:
            raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unknown message type {_short(kind)}")
        try:
            message = _FAST_DECODERS[cls](document)
        except compiled.Irregular:  # the reference checker decides, and names what is wrong
            message = cls(**_decode_fields(cls, document, kind))
    except ProtocolError as exc:
        exc.request_id = request_id
        raise
    envelope = _new_envelope(Envelope)
    envelope.__dict__.update(message=message, id=request_id, reply_to=reply_to, protocol=version)
    return envelope


def decode(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """The message in ``data``; :class:`ProtocolError` naming what is wrong otherwise."""
    return decode_envelope(data, max_bytes).message


# -- field checking, built once per type from its annotations -------------------------------

Checker = Callable[[Any, str], Any]  # (value, where) -> value as the dataclass wants it


def _describe(value: Any) -> str:
    if value is None:
        return "nil"
    if isinstance(value, bool):
        return f"the boolean {value}"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {_short(value)}"
    if isinstance(value, bytes):
        return f"{len(value)} bytes"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return f"a map of {len(value)}"
    return type(value).__name__


def _short(text: str, limit: int = 60) -> str:
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _fail(where: str, expected: str, value: Any) -> ProtocolError:
    return ProtocolError(ErrorCode.INVALID_FIELD, f"{where} must be {expected}, got {_describe(value)}")


def _scalar(kind: type) -> Checker:
    def check(value: Any, where: str) -> Any:
        if kind is float:
            if type(value) is int:  # msgpack packs 30.0 as a float, but other senders may not
                value = float(value)
            if type(value) is not float or not math.isfinite(value):
                raise _fail(where, "a finite number", value)
            return value
        if type(value) is not kind:
            expected = {str: "a string", int: "an integer", bool: "a boolean", bytes: "bytes"}[kind]
            raise _fail(where, expected, value)
        return value

    return check


def _any(value: Any, where: str) -> Any:
    """Any msgpack value, with string keys in every map (msgpack allows bytes keys)."""
    stack = [(value, where)]
    while stack:
        item, at = stack.pop()
        if isinstance(item, dict):
            for k, v in item.items():
                if not isinstance(k, str):
                    raise _fail(f"{at} keys", "strings", k)
                stack.append((v, f"{at}.{k}"))
        elif isinstance(item, list):
            stack.extend((v, f"{at}[{i}]") for i, v in enumerate(item))
    return value


def _checker(annotation: Any, owner: type) -> Checker:
    if annotation is Any:
        return _any
    if annotation in (str, int, float, bool, bytes):
        return _scalar(annotation)
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
        inner = _checker(next(a for a in args if a is not type(None)), owner)
        return lambda value, where: None if value is None else inner(value, where)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = _checker(args[0], owner)

        def check_array(value: Any, where: str) -> Any:
            if not isinstance(value, list):
                raise _fail(where, "an array", value)
            return tuple(item(v, f"{where}[{i}]") for i, v in enumerate(value))

        return check_array
    if origin is dict and args[0] is str:
        item = _checker(args[1], owner)

        def check_map(value: Any, where: str) -> Any:
            if not isinstance(value, dict):
                raise _fail(where, "a map", value)
            out = {}
            for k, v in value.items():
                if not isinstance(k, str):
                    raise _fail(f"{where} keys", "strings", k)
                out[k] = item(v, f"{where}.{k}")
            return out

        return check_map
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        _schema(annotation)  # a nested record's own field types are checked now, not on first use

        def check_record(value: Any, where: str) -> Any:
            if not isinstance(value, dict):
                raise _fail(where, f"a {annotation.__name__} map", value)
            return annotation(**_decode_fields(annotation, value, where))

        return check_record
    raise TypeError(f"{owner.__name__}: field type {annotation!r} is not in the protocol's vocabulary")


@functools.cache
def _schema(cls: type) -> tuple[tuple[str, Checker, bool], ...]:
    """(name, checker, required) per field of a message or record class."""
    hints = typing.get_type_hints(cls)
    schema = []
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        schema.append((f.name, _checker(hints[f.name], cls), required))
    return tuple(schema)


def field_types(cls: type) -> dict[str, str]:
    """Each field's declared type as text (the spec test compares these with the doc)."""
    hints = typing.get_type_hints(cls)
    return {f.name: _type_text(hints[f.name]) for f in dataclasses.fields(cls)}


_WIRE_NAMES = {str: "string", int: "integer", float: "float", bool: "boolean", bytes: "binary"}


def _type_text(annotation: Any) -> str:
    """The spec's name of a field type: ``integer``, ``array of string``, ``float or nil``..."""
    if annotation is Any:
        return "any"
    if annotation in _WIRE_NAMES:
        return _WIRE_NAMES[annotation]
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return annotation.__name__
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (types.UnionType, typing.Union):
        return " or ".join("nil" if a is type(None) else _type_text(a) for a in args)
    if origin is tuple:
        return f"array of {_type_text(args[0])}"
    if origin is dict:
        return f"map of {_type_text(args[1])}"
    raise TypeError(f"no text for {annotation!r}")


def _decode_fields(cls: type, document: dict[str, Any], where: str) -> dict[str, Any]:
    values = {}
    for name, check, required in _schema(cls):
        if name not in document:
            if required:
                raise ProtocolError(ErrorCode.INVALID_FIELD, f"{where}: missing field {name!r}")
            continue
        values[name] = check(document[name], f"{where}.{name}")
    return values


def _check_vocabulary() -> None:
    """Import-time: every message type's fields are checkable and none shadows the envelope."""
    for kind, cls in MESSAGE_TYPES.items():
        clash = {f.name for f in dataclasses.fields(cls)} & set(ENVELOPE_KEYS)
        if clash:
            raise TypeError(f"message type {kind!r}: field(s) {sorted(clash)} shadow the envelope")
        _schema(cls)


_check_vocabulary()
# Built once, here: per message type the straight-line decoder and encoder (compiled.py).
_FAST_DECODERS = {cls: compiled.decoder(cls) for cls in MESSAGE_TYPES.values()}
_FAST_ENCODERS = {cls: compiled.encoder(cls) for cls in MESSAGE_TYPES.values()}
_new_envelope = object.__new__  # Envelope is frozen: its fields go straight into __dict__
