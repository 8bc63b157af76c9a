"""The generated fast path agrees with the codec's reference checker on every input.

``compiled`` either returns what the reference would (equal value, same types) or says
``Irregular`` and leaves the input to the reference; it must never accept what the
reference refuses. Random documents are built per field type, mixing valid values, edge
values (NaN, infinities, ints in float fields, booleans in int fields, tuples for lists)
and arbitrary msgpack values, with fields dropped and unknown ones added.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from global_server.protocol import MESSAGE_TYPES, ProtocolError, decode, encode
from global_server.protocol import messages as m
from global_server.protocol.codec import _decode_fields, _plain
from global_server.protocol.compiled import Irregular, decoder, encoder

junk = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=8) | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=3)
    | st.dictionaries(st.text(max_size=6) | st.binary(max_size=3), children, max_size=3),
    max_leaves=8,
)


def values_for(annotation: Any, depth: int = 0) -> st.SearchStrategy[Any]:
    """Mostly valid values of ``annotation`` (as msgpack gives them), sometimes anything."""
    if annotation is typing.Any:
        valid: st.SearchStrategy[Any] = junk
    elif annotation is float:
        valid = st.floats() | st.integers(-(2**63), 2**64 - 1) | st.booleans()
    elif annotation is int:
        valid = st.integers(-(2**63), 2**64 - 1) | st.booleans()
    elif annotation in (str, bool, bytes):
        valid = st.from_type(annotation)
    else:
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
        if origin in (types.UnionType, typing.Union):
            valid = st.none() | values_for(next(a for a in args if a is not type(None)), depth)
        elif origin is tuple:
            items = values_for(args[0], depth + 1)
            valid = st.lists(items, max_size=3) | st.lists(items, max_size=2).map(tuple)
        elif origin is dict:
            valid = st.dictionaries(st.text(max_size=4) | st.binary(max_size=2), values_for(args[1], depth + 1), max_size=3)
        else:
            valid = documents(annotation, depth + 1)
    return valid | junk if depth < 3 else valid


def documents(cls: type, depth: int = 0) -> st.SearchStrategy[dict[str, Any]]:
    hints = typing.get_type_hints(cls)
    fields = {f.name: st.one_of(st.just(dataclasses.MISSING), values_for(hints[f.name], depth)) for f in dataclasses.fields(cls)}
    return st.fixed_dictionaries(fields, optional={"future_field": junk}).map(
        lambda d: {k: v for k, v in d.items() if v is not dataclasses.MISSING}
    )


def _same(a: Any, b: Any) -> bool:
    """Equal, with equal types all the way down (1 == 1.0 == True is not enough here)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if dataclasses.is_dataclass(a):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    return bool(a == b)


KINDS = sorted(MESSAGE_TYPES)


@st.composite
def typed_documents(draw: st.DrawFn) -> tuple[type, dict[str, Any]]:
    cls = MESSAGE_TYPES[draw(st.sampled_from(KINDS))]
    return cls, draw(documents(cls))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(typed_documents())
def test_the_fast_decoder_accepts_only_what_the_reference_accepts_and_builds_the_same(case: tuple[type, dict]) -> None:
    cls, document = case
    try:
        reference: Any = cls(**_decode_fields(cls, document, cls.TYPE))
    except ProtocolError as exc:
        reference = exc
    try:
        fast = decoder(cls)(document)
    except Irregular:
        return  # the codec asks the reference: nothing to compare
    assert not isinstance(reference, ProtocolError), f"fast path accepted what the reference refuses: {reference}"
    assert _same(fast, reference)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(typed_documents())
def test_the_fast_encoder_accepts_only_what_the_reference_accepts_and_packs_the_same(case: tuple[type, dict]) -> None:
    cls, document = case
    try:  # a message built however the document says (the reference may refuse it later)
        message = cls(**{k: v for k, v in document.items() if k != "future_field"})
    except TypeError:
        return  # a required field is missing: no message to encode
    body = _plain(message)
    try:
        _decode_fields(cls, body, cls.TYPE)
        reference: Any = body
    except ProtocolError as exc:
        reference = exc
    try:
        fast = encoder(cls)(message)
    except Irregular:
        return
    assert not isinstance(reference, ProtocolError), f"fast path accepted what the reference refuses: {reference}"
    assert _same(fast, reference)


def test_every_message_type_takes_the_fast_path_both_ways() -> None:
    # the two properties above return early on Irregular: without this they would pass
    # for a fast path that refused everything
    from tests.test_protocol_codec import _build

    for kind, cls in MESSAGE_TYPES.items():
        message = _build(cls)
        body = _plain(message)
        assert _same(encoder(cls)(message), body), kind
        assert _same(decoder(cls)(body), cls(**_decode_fields(cls, body, cls.TYPE))), kind


def test_the_fast_path_builds_frozen_equal_hashable_messages() -> None:
    cams = tuple(m.CameraTelemetry(f"cam_{i}", 1000, 30.0, 0, 0, 999, 0, "ok", drift_ppm=1.5) for i in range(11))
    sent = m.Telemetry("local1", 5, None, "recording", cams, 100.0, 0.5, 10.0, 20.0, "synchronised")
    got = decode(encode(sent))
    assert got == sent and hash(got) == hash(sent) and type(got.cameras) is tuple
    assert type(got.cameras[0]) is m.CameraTelemetry and got.cameras[0].lag_ns is None  # default filled
    try:
        got.host = "other"  # type: ignore[misc]
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("a decoded message must stay frozen")


def test_a_message_with_a_record_given_as_a_map_still_encodes_through_the_reference() -> None:
    report = m.SessionReport("s", "finalized", 1, 1, 0, {"cam_1": {"expected": 1, "received": 1, "gaps": 0}}, {})  # type: ignore[dict-item]
    assert decode(encode(report)).cameras == {"cam_1": m.CameraReport(1, 1, 0)}
    assert msgpack.unpackb(encode(m.TriggerArm(30)))["rate_hz"] == 30  # an int stays an int on the wire
