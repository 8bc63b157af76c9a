"""The pose stream's wire format: round trips, the spec's version, bad messages rejected by name."""

from __future__ import annotations

import pathlib
import re

import msgpack
import numpy as np
import pytest

from inference.geometry.skeleton import MACAQUE
from inference.stream.messages import (
    PROTOCOL_VERSION,
    AnimalPose,
    MessageError,
    StreamMeta,
    decode_meta,
    decode_pose,
    encode_meta,
    encode_pose,
    file_digest,
    pose_to_json,
)

SPEC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "pose-stream.md"


def animal(animal_id: int = 0) -> AnimalPose:
    positions = np.arange(39, dtype=float).reshape(13, 3) / 10
    positions[12] = np.nan
    return AnimalPose(animal_id, positions, np.linspace(0, 1, 13), np.arange(13) % 4)


def body(**changes: object) -> bytes:
    message = msgpack.unpackb(encode_pose("s1", 7, 10**18, 10**18 + 5, 3, [animal()]))
    message.update(changes)
    return msgpack.packb(message)


def test_pose_round_trip_keeps_every_value_and_nan() -> None:
    pose = decode_pose(encode_pose("s1", 7, 10**18, 10**18 + 5, 3, [animal(0), animal(4)]), received_ns=99)
    assert (pose.session, pose.trigger_index, pose.trigger_time_ns, pose.publish_time_ns, pose.seq) == (
        "s1", 7, 10**18, 10**18 + 5, 3,
    )
    assert pose.trigger_clock == pose.publish_clock == "CLOCK_REALTIME"
    assert pose.ids == (0, 4) and pose.received_ns == 99
    assert pose.positions.shape == (2, 13, 3)
    np.testing.assert_array_equal(pose.animal(4).positions, animal().positions)  # NaN == NaN here
    np.testing.assert_allclose(pose.animals[0].confidence, np.linspace(0, 1, 13), rtol=1e-6)
    assert pose.animals[0].views.tolist() == (np.arange(13) % 4).tolist()
    assert not pose.animals[0].positions.flags.writeable
    with pytest.raises(KeyError, match=r"^'no animal 2 at trigger index 7; ids \[0, 4\]'$"):
        pose.animal(2)


def test_positions_travel_as_little_endian_float64_bytes() -> None:
    raw = msgpack.unpackb(encode_pose("s", 0, 0, 0, 0, [animal()]))["animals"][0]
    assert isinstance(raw["positions"], bytes) and len(raw["positions"]) == 39 * 8
    np.testing.assert_array_equal(np.frombuffer(raw["positions"], "<f8").reshape(13, 3), animal().positions)
    assert len(encode_pose("s", 0, 0, 0, 0, [animal()])) < 600  # one animal, compact


def test_meta_round_trip_carries_design_order_and_digests(tmp_path: pathlib.Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("x = 1\n")
    meta = StreamMeta(rig_digest=file_digest(rig), meta_interval_s=0.5)
    back = decode_meta(encode_meta(meta, session="s", publish_time_ns=1))
    assert back.landmarks == MACAQUE.landmarks and back.landmarks[2] == "neck"
    assert back.skeleton == MACAQUE.edges
    assert back.units["position"] == "m" and back.clocks["trigger_time_ns"] == "CLOCK_REALTIME"
    assert re.fullmatch(r"sha256:[0-9a-f]{64}", back.rig_digest) and back.calibration_digest is None
    assert back.meta_interval_s == 0.5


def test_the_spec_documents_this_protocol_version() -> None:
    match = re.search(r"^Protocol version: \*\*(\d+)\*\*", SPEC.read_text(), re.MULTILINE)
    assert match is not None, f"{SPEC} names no 'Protocol version: **N**'"
    assert int(match.group(1)) == PROTOCOL_VERSION


def test_unknown_fields_are_tolerated() -> None:
    assert decode_pose(body(future_field=[1, 2])).trigger_index == 7


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"\xc1", r"^body is not msgpack \(.*\)$"),
        (msgpack.packb([1, 2]), r"^body is a msgpack list, expected a map$"),
        (body(format="other"), r"^field 'format' = 'other': expected 'oms-pose-stream'$"),
        (body(version=2), r"^field 'version' = 2: this client reads version 1$"),
        (body(type="meta"), r"^field 'type' = 'meta' on topic 'pose': expected 'pose'$"),
        (body(trigger_index=-1), r"^field 'trigger_index' = -1: expected a non-negative integer$"),
        (body(trigger_index=True), r"^field 'trigger_index' = True: expected a non-negative integer$"),
        (body(session=None), r"^field 'session' = None: expected a string$"),
        (body(animals={}), r"^field 'animals' = \{\}: expected an array of animal maps$"),
        (body(animals=[5]), r"^animals\[0\] is a int: expected a map$"),
        (
            body(animals=[{"id": 0, "positions": b"\0" * 300, "confidence": b"\0" * 52, "views": b"\0" * 13}]),
            r"^animals\[0\]\.positions: 300 bytes, expected 312 \(39 <f8\)$",
        ),
        (
            body(animals=[{"id": 0, "positions": [0.0] * 39, "confidence": b"\0" * 52, "views": b"\0" * 13}]),
            r"^field 'positions' = \[0\.0, .*: expected bin of 39 <f8 values$",
        ),
        (b"\0" * (2 << 20), r"^pose message of 2097152 bytes: expected at most 1048576$"),
    ],
)
def test_bad_pose_messages_are_rejected_naming_the_field(payload: bytes, message: str) -> None:
    with pytest.raises(MessageError, match=message):
        decode_pose(payload)


def test_repeated_animal_ids_are_rejected() -> None:
    one = msgpack.unpackb(encode_pose("s", 0, 0, 0, 0, [animal()]))["animals"][0]
    with pytest.raises(MessageError, match=r"^animals\[1\]\.id = 0 repeated$"):
        decode_pose(body(animals=[one, one]))


def test_bad_meta_is_rejected() -> None:
    good = msgpack.unpackb(encode_meta(StreamMeta(), session="s", publish_time_ns=0))
    with pytest.raises(MessageError, match=r"^field 'skeleton' entry \[2, 99\]: expected \[parent, child\] landmark indices$"):
        decode_meta(msgpack.packb({**good, "skeleton": [[2, 99]]}))
    with pytest.raises(MessageError, match=r"^field 'meta_interval_s' = 0: expected a positive number of seconds$"):
        decode_meta(msgpack.packb({**good, "meta_interval_s": 0}))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"positions": np.zeros((13, 2))}, r"^animal 0: positions of shape \(13, 2\), expected \(J, 3\)$"),
        ({"confidence": np.zeros(12)}, r"^animal 0: confidence of shape \(12,\), expected \(13,\)$"),
        ({"views": np.full(13, 300)}, r"^animal 0: views must be integers in 0\.\.255, got \[300, .*\]$"),
        ({"id": -1}, r"^animal id -1: expected an integer in 0\.\.2\*\*32-1$"),
    ],
)
def test_animal_pose_checks_its_arrays(kwargs: dict, message: str) -> None:
    arguments = {"id": 0, "positions": np.zeros((13, 3)), "confidence": np.zeros(13), "views": np.zeros(13, int)}
    with pytest.raises(MessageError, match=message):
        AnimalPose(**{**arguments, **kwargs})


def test_json_form_writes_nan_as_null() -> None:
    pose = decode_pose(encode_pose("s", 1, 2, 3, 4, [animal()]))
    doc = pose_to_json(pose)
    assert doc["animals"][0]["positions"][12] == [None, None, None]
    assert doc["animals"][0]["positions"][1] == pytest.approx([0.3, 0.4, 0.5])
    assert doc["landmarks"][0] == "nose"
