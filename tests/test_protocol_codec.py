"""The codec: round trips, and every bad input refused with a ProtocolError naming it."""

from __future__ import annotations

import dataclasses

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from global_server.protocol import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Arm,
    CameraReport,
    CameraTelemetry,
    Configure,
    Error,
    ErrorCode,
    ProtocolError,
    Register,
    SessionReport,
    Telemetry,
    decode,
    decode_envelope,
    encode,
)
from global_server.protocol.codec import compatible, parse_version


def _raw(**fields: object) -> bytes:
    return msgpack.packb({"protocol": PROTOCOL_VERSION, **fields}, use_bin_type=True)


TELEMETRY = Telemetry(
    host="local1",
    sent_ns=123,
    session="s1",
    state="recording",
    cameras=(CameraTelemetry("cam_1", 10, 30.0, 0, 1, 9, 2, "ok", drift_ppm=12.5),),
    disk_write_mb_s=431.0,
    disk_fill=0.25,
    cpu_percent=40.0,
    memory_percent=12.0,
    clock_sync="synchronised (chrony)",
)


def test_a_message_round_trips_with_its_envelope() -> None:
    envelope = decode_envelope(encode(TELEMETRY, id=7))
    assert envelope.message == TELEMETRY
    assert (envelope.id, envelope.reply_to, envelope.protocol) == (7, None, PROTOCOL_VERSION)


def test_maps_of_records_and_free_form_metadata_round_trip() -> None:
    report = SessionReport(
        "s1", "finalized", 90, 89, 1, {"cam_4": CameraReport(90, 89, 1)}, {"local1": "/ring/s1"},
        manifest={"subject": "m1", "nested": [1, {"a": None}]},
    )
    assert decode(encode(report)) == report


def test_unknown_fields_are_ignored_and_defaults_filled() -> None:
    message = decode(_raw(type="register", host="h", software_version="0.1", cameras=["cam_1"], pid=5, future=1))
    assert message == Register("h", "0.1", ("cam_1",), 5, session=None)


def test_an_integer_is_accepted_for_a_float_field() -> None:
    message = decode(_raw(type="trigger_arm", rate_hz=30))
    assert message.rate_hz == 30.0 and type(message.rate_hz) is float


@pytest.mark.parametrize(
    ("data", "code", "match"),
    [
        (b"\xc1", ErrorCode.MALFORMED, r"^not a msgpack message: "),
        (msgpack.packb([1, 2]), ErrorCode.MALFORMED, r"^a message must be a msgpack map, got an array of 2$"),
        (msgpack.packb({1: 2}), ErrorCode.MALFORMED, r"^not a msgpack message: .*strict_map_key"),
        (msgpack.packb({b"protocol": 1}, use_bin_type=True), ErrorCode.MALFORMED, r"^map keys must be strings, got b'protocol'$"),
        (msgpack.packb({"a": msgpack.ExtType(1, b"x")}), ErrorCode.MALFORMED, r"^not a msgpack message: "),
        (msgpack.packb({"type": "arm"}), ErrorCode.INVALID_FIELD, r"^envelope field 'protocol' must be a version string such as '1\.0', got nil$"),
        (msgpack.packb({"protocol": "one", "type": "arm"}), ErrorCode.INVALID_FIELD, r"^envelope field 'protocol': a protocol version must be 'MAJOR.MINOR', got 'one'$"),
        (msgpack.packb({"protocol": "2.0", "type": "arm"}), ErrorCode.VERSION_MISMATCH, r"^protocol version 2\.0 is not compatible with this side's 1\.0$"),
        (_raw(type="launch_missiles"), ErrorCode.UNKNOWN_TYPE, r"^unknown message type 'launch_missiles'$"),
        (_raw(type=3), ErrorCode.INVALID_FIELD, r"^envelope field 'type' must be a string, got the number 3$"),
        (_raw(type="arm"), ErrorCode.INVALID_FIELD, r"^arm: missing field 'session'$"),
        (_raw(type="arm", session=1), ErrorCode.INVALID_FIELD, r"^arm\.session must be a string, got the number 1$"),
        (_raw(type="trigger_start", pulses=2.0), ErrorCode.INVALID_FIELD, r"^trigger_start\.pulses must be an integer, got the number 2\.0$"),
        (_raw(type="trigger_start", pulses=True), ErrorCode.INVALID_FIELD, r"^trigger_start\.pulses must be an integer, got the boolean True$"),
        (_raw(type="trigger_arm", rate_hz=float("nan")), ErrorCode.INVALID_FIELD, r"^trigger_arm\.rate_hz must be a finite number, got the number nan$"),
        (_raw(type="register", host="h", software_version="1", cameras=["a", 2], pid=1), ErrorCode.INVALID_FIELD, r"^register\.cameras\[1\] must be a string, got the number 2$"),
        (_raw(type="configure", session="s", rig_toml="", calibration_toml="", metadata={"a": {b"k": 1}}), ErrorCode.INVALID_FIELD, r"^configure\.metadata\.a keys must be strings, got 1 bytes$"),
        (_raw(type="arm", session="s", id=-1), ErrorCode.INVALID_FIELD, r"^envelope field 'id' must be an integer 0\.\.9223372036854775807, got the number -1$"),
        (_raw(type="telemetry", host="h", sent_ns=1, session=None, state="x", cameras=[{"camera": "c"}], disk_write_mb_s=1, disk_fill=0, cpu_percent=0, memory_percent=0, clock_sync="u"), ErrorCode.INVALID_FIELD, r"^telemetry\.cameras\[0\]: missing field 'frames'$"),
    ],
)
def test_bad_messages_are_refused_naming_what_is_wrong(data: bytes, code: ErrorCode, match: str) -> None:
    with pytest.raises(ProtocolError, match=match) as caught:
        decode(data)
    assert caught.value.code is code


def test_an_oversize_message_is_refused_before_unpacking() -> None:
    with pytest.raises(ProtocolError, match=r"^message of 101 bytes is over the 100-byte limit$") as caught:
        decode(b"\x00" * 101, max_bytes=100)
    assert caught.value.code is ErrorCode.OVERSIZE


def test_the_request_id_of_a_refused_message_is_kept_for_the_error_reply() -> None:
    with pytest.raises(ProtocolError) as caught:
        decode(_raw(type="arm", id=41))
    assert caught.value.request_id == 41


def test_an_error_reply_is_readable_across_major_versions() -> None:
    data = msgpack.packb({"protocol": "2.3", "type": "error", "code": "failed", "message": "no"})
    assert decode(data) == Error("failed", "no")


def test_encode_refuses_what_a_receiver_would_refuse() -> None:
    with pytest.raises(ProtocolError, match=r"^arm\.session must be a string, got the number 5$"):
        encode(Arm(session=5))  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match=r"^configure: cannot encode: "):
        encode(Configure("s", "", "", metadata={"x": object()}))


def test_versions() -> None:
    assert parse_version("1.12") == (1, 12)
    assert compatible("1.9") and not compatible("2.0")
    with pytest.raises(ValueError, match=r"^a protocol version must be 'MAJOR.MINOR', got '1'$"):
        parse_version("1")


# -- property-based: random and mutated messages never crash the decoder --------------------

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=20) | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5),
    max_leaves=20,
)


def _sample_message(cls: type) -> dict:
    """A valid body for ``cls`` built from its field types' simplest values."""
    return msgpack.unpackb(encode(_build(cls)))


def _build(cls: type) -> object:
    import typing

    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        values[f.name] = _simplest(hints[f.name])
    return cls(**values)


def _simplest(annotation: object) -> object:
    import types
    import typing

    simple = {str: "x", int: 1, float: 1.5, bool: True, bytes: b"b"}
    if annotation in simple:
        return simple[annotation]
    if annotation is typing.Any:
        return {"k": [1, "v"]}
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (types.UnionType, typing.Union):
        return _simplest(next(a for a in args if a is not type(None)))
    if origin is tuple:
        return (_simplest(args[0]),)
    if origin is dict:
        return {"k": _simplest(args[1])}
    return _build(annotation)  # type: ignore[arg-type]


VALID_BODIES = {kind: _sample_message(cls) for kind, cls in MESSAGE_TYPES.items()}


def test_every_message_type_round_trips() -> None:
    for kind, cls in MESSAGE_TYPES.items():
        message = _build(cls)
        assert decode(encode(message)) == message, kind


def _decode_or_refuse(data: bytes) -> None:
    try:
        decode(data)
    except ProtocolError as exc:
        assert str(exc) and "\n" not in str(exc)
        assert isinstance(exc.code, ErrorCode)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=200))
def test_random_bytes_are_refused_never_crash(data: bytes) -> None:
    _decode_or_refuse(data)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(sorted(VALID_BODIES)),
    drop=st.lists(st.integers(0, 63), max_size=3),
    retype=st.lists(st.tuples(st.integers(0, 63), msgpack_values), max_size=3),
    extra=st.dictionaries(st.text(max_size=12), msgpack_values, max_size=3),
)
def test_mutated_messages_are_refused_or_accepted_never_crash(
    kind: str, drop: list[int], retype: list[tuple[int, object]], extra: dict
) -> None:
    body = dict(VALID_BODIES[kind])
    fields = sorted(body)  # the envelope keys too: they get dropped and retyped as well
    for pick in drop:
        body.pop(fields[pick % len(fields)], None)
    for pick, value in retype:
        body[fields[pick % len(fields)]] = value
    body.update(extra)
    _decode_or_refuse(msgpack.packb(body, use_bin_type=True))


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(sorted(VALID_BODIES)), position=st.integers(0, 10_000), byte=st.integers(0, 255))
def test_byte_flipped_messages_never_crash(kind: str, position: int, byte: int) -> None:
    data = bytearray(msgpack.packb(VALID_BODIES[kind], use_bin_type=True))
    data[position % len(data)] = byte
    _decode_or_refuse(bytes(data))
    _decode_or_refuse(bytes(data[: position % len(data)]))  # truncated
