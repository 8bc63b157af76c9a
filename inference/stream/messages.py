"""The pose stream's wire format (docs/pose-stream.md): typed poses and meta, msgpack codec.

Every message is two ZeroMQ frames: the topic (``b"pose"`` or ``b"meta"``) and a msgpack
map carrying ``format``, ``version`` and ``type``. Positions travel as raw little-endian
float64 bytes (a msgpack ``bin``), confidences as float32, view counts as uint8, so a
pose of one animal is ~470 bytes and decodes without a per-number loop. Receivers
tolerate unknown fields; a message that breaks the spec raises :class:`MessageError`
naming the offending field and what was expected.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from inference.geometry.skeleton import MACAQUE, Skeleton

FORMAT = "oms-pose-stream"
PROTOCOL_VERSION = 1  # docs/pose-stream.md "Version"; a test checks the two agree
POSE_TOPIC = b"pose"
META_TOPIC = b"meta"
TOPICS = (POSE_TOPIC, META_TOPIC)
MAX_MESSAGE_BYTES = 1 << 20  # larger bodies are rejected before msgpack sees them
MAX_ANIMALS = 64
DEFAULT_CLOCK = "CLOCK_REALTIME"  # time.time_ns() on the publishing host
POSITION_DTYPE = np.dtype("<f8")
CONFIDENCE_DTYPE = np.dtype("<f4")
VIEWS_DTYPE = np.dtype("u1")


class MessageError(ValueError):
    """A pose-stream message that breaks the spec (the message says which field and why)."""


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class AnimalPose:
    """One animal's 3D pose at one trigger index.

    ``positions`` (J, 3) float64 metres in the studio frame, NaN where a landmark is
    missing; ``confidence`` (J,) float32 in [0, 1] (NaN where missing); ``views`` (J,)
    number of camera views that supported each landmark (0 where missing). Arrays are
    stored read-only copies.
    """

    id: int
    positions: np.ndarray
    confidence: np.ndarray
    views: np.ndarray

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int | np.integer) or not 0 <= self.id < 2**32:
            raise MessageError(f"animal id {self.id!r}: expected an integer in 0..2**32-1")
        positions = np.array(self.positions, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise MessageError(f"animal {self.id}: positions of shape {positions.shape}, expected (J, 3)")
        n = positions.shape[0]
        confidence = np.array(self.confidence, dtype=np.float32)
        if confidence.shape != (n,):
            raise MessageError(f"animal {self.id}: confidence of shape {confidence.shape}, expected ({n},)")
        views_in = np.asarray(self.views)
        if views_in.shape != (n,):
            raise MessageError(f"animal {self.id}: views of shape {views_in.shape}, expected ({n},)")
        if views_in.size and (not np.issubdtype(views_in.dtype, np.integer) or views_in.min() < 0 or views_in.max() > 255):
            raise MessageError(f"animal {self.id}: views must be integers in 0..255, got {views_in.tolist()}")
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "positions", _readonly(positions))
        object.__setattr__(self, "confidence", _readonly(confidence))
        object.__setattr__(self, "views", _readonly(views_in.astype(np.uint8)))

    @property
    def n_landmarks(self) -> int:
        return self.positions.shape[0]


@dataclass(frozen=True, eq=False)
class Pose:
    """The 3D poses of every animal at one trigger index, as a subscriber receives them.

    ``seq`` counts the publisher's pose messages (0-based, +1 each): a gap is a message
    this subscriber lost. Times are integer ns on the clocks named; ``received_ns`` is
    ``time.time_ns()`` on the subscriber when the message was read (0 when not received).
    """

    session: str
    trigger_index: int
    trigger_time_ns: int
    trigger_clock: str
    publish_time_ns: int
    publish_clock: str
    seq: int
    animals: tuple[AnimalPose, ...]
    received_ns: int = 0

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.animals)

    @property
    def positions(self) -> np.ndarray:
        """(A, J, 3) float64 positions of every animal, in ``animals`` order."""
        if not self.animals:
            return np.empty((0, MACAQUE.n_landmarks, 3))
        return np.stack([a.positions for a in self.animals])

    def animal(self, animal_id: int) -> AnimalPose:
        for a in self.animals:
            if a.id == animal_id:
                return a
        raise KeyError(f"no animal {animal_id} at trigger index {self.trigger_index}; ids {list(self.ids)}")

    @property
    def latency_ns(self) -> int | None:
        """Publish-to-receive delay, when both times are on the same clock."""
        if not self.received_ns or self.publish_clock != DEFAULT_CLOCK:
            return None
        return self.received_ns - self.publish_time_ns


@dataclass(frozen=True)
class StreamMeta:
    """What a subscriber needs to read the poses: sent on subscription and periodically."""

    landmarks: tuple[str, ...] = MACAQUE.landmarks
    skeleton: tuple[tuple[int, int], ...] = MACAQUE.edges
    units: Mapping[str, str] = field(
        default_factory=lambda: {"position": "m", "time": "ns", "frame": "studio"}
    )
    clocks: Mapping[str, str] = field(
        default_factory=lambda: {"trigger_time_ns": DEFAULT_CLOCK, "publish_time_ns": DEFAULT_CLOCK}
    )
    rig_digest: str | None = None
    calibration_digest: str | None = None
    meta_interval_s: float = 1.0
    version: int = PROTOCOL_VERSION

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton = MACAQUE, **kwargs: Any) -> StreamMeta:
        return cls(landmarks=skeleton.landmarks, skeleton=skeleton.edges, **kwargs)


def file_digest(path: str | os.PathLike[str]) -> str:
    """``sha256:<hex>`` of a file's bytes: the rig and calibration digests of ``meta``."""
    with open(path, "rb") as f:
        return "sha256:" + hashlib.file_digest(f, "sha256").hexdigest()


# --- encoding -------------------------------------------------------------------------


def encode_pose(
    session: str,
    trigger_index: int,
    trigger_time_ns: int,
    publish_time_ns: int,
    seq: int,
    animals: Sequence[AnimalPose],
    *,
    trigger_clock: str = DEFAULT_CLOCK,
    publish_clock: str = DEFAULT_CLOCK,
) -> bytes:
    """The msgpack body of one ``pose`` message."""
    return msgpack.packb(
        {
            "format": FORMAT,
            "version": PROTOCOL_VERSION,
            "type": "pose",
            "seq": seq,
            "session": session,
            "trigger_index": trigger_index,
            "trigger_time_ns": trigger_time_ns,
            "trigger_clock": trigger_clock,
            "publish_time_ns": publish_time_ns,
            "publish_clock": publish_clock,
            "animals": [
                {
                    "id": a.id,
                    "positions": a.positions.astype(POSITION_DTYPE, copy=False).tobytes(),
                    "confidence": a.confidence.astype(CONFIDENCE_DTYPE, copy=False).tobytes(),
                    "views": a.views.tobytes(),
                }
                for a in animals
            ],
        }
    )


def encode_meta(meta: StreamMeta, *, session: str, publish_time_ns: int) -> bytes:
    """The msgpack body of one ``meta`` message."""
    return msgpack.packb(
        {
            "format": FORMAT,
            "version": meta.version,
            "type": "meta",
            "session": session,
            "publish_time_ns": publish_time_ns,
            "landmarks": list(meta.landmarks),
            "skeleton": [list(e) for e in meta.skeleton],
            "units": dict(meta.units),
            "clocks": dict(meta.clocks),
            "rig_digest": meta.rig_digest,
            "calibration_digest": meta.calibration_digest,
            "meta_interval_s": meta.meta_interval_s,
            "encoding": {"positions": "<f8", "confidence": "<f4", "views": "u1"},
        }
    )


# --- decoding and validation ----------------------------------------------------------


def _field(body: Mapping[str, Any], name: str, kinds: type | tuple[type, ...], what: str) -> Any:
    if name not in body:
        raise MessageError(f"field {name!r} missing; expected {what}")
    value = body[name]
    if isinstance(value, bool) or not isinstance(value, kinds):
        raise MessageError(f"field {name!r} = {_short(value)}: expected {what}")
    return value


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _non_negative_int(body: Mapping[str, Any], name: str) -> int:
    value = _field(body, name, int, "a non-negative integer")
    if value < 0:
        raise MessageError(f"field {name!r} = {value}: expected a non-negative integer")
    return value


def _body(payload: bytes, topic: bytes) -> dict[str, Any]:
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError(f"{topic.decode(errors='replace')} message of {len(payload)} bytes: expected at most {MAX_MESSAGE_BYTES}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage; all mean the same here
        raise MessageError(f"body is not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(body, dict):
        raise MessageError(f"body is a msgpack {type(body).__name__}, expected a map")
    if body.get("format") != FORMAT:
        raise MessageError(f"field 'format' = {_short(body.get('format'))}: expected {FORMAT!r}")
    version = body.get("version")
    if version != PROTOCOL_VERSION:
        raise MessageError(f"field 'version' = {_short(version)}: this client reads version {PROTOCOL_VERSION}")
    expected_type = topic.decode()
    if body.get("type") != expected_type:
        raise MessageError(f"field 'type' = {_short(body.get('type'))} on topic {expected_type!r}: expected {expected_type!r}")
    return body


def _array(animal: Mapping[str, Any], name: str, dtype: np.dtype, count: int, index: int) -> np.ndarray:
    raw = _field(animal, name, bytes, f"bin of {count} {dtype.str} values")
    if len(raw) != count * dtype.itemsize:
        raise MessageError(
            f"animals[{index}].{name}: {len(raw)} bytes, expected {count * dtype.itemsize} ({count} {dtype.str})"
        )
    return _readonly(np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="), copy=True))


def decode_pose(payload: bytes, *, n_landmarks: int = MACAQUE.n_landmarks, received_ns: int = 0) -> Pose:
    """A :class:`Pose` from a ``pose`` body; :class:`MessageError` if it breaks the spec."""
    body = _body(payload, POSE_TOPIC)
    animals_raw = _field(body, "animals", list, "an array of animal maps")
    if len(animals_raw) > MAX_ANIMALS:
        raise MessageError(f"field 'animals' has {len(animals_raw)} entries: expected at most {MAX_ANIMALS}")
    animals = []
    seen: set[int] = set()
    for i, raw in enumerate(animals_raw):
        if not isinstance(raw, dict):
            raise MessageError(f"animals[{i}] is a {type(raw).__name__}: expected a map")
        try:
            animal_id = _non_negative_int(raw, "id")
        except MessageError as exc:
            raise MessageError(f"animals[{i}].{exc}") from None
        if animal_id in seen:
            raise MessageError(f"animals[{i}].id = {animal_id} repeated")
        seen.add(animal_id)
        positions = _array(raw, "positions", POSITION_DTYPE, n_landmarks * 3, i).reshape(n_landmarks, 3)
        confidence = _array(raw, "confidence", CONFIDENCE_DTYPE, n_landmarks, i)
        views = _array(raw, "views", VIEWS_DTYPE, n_landmarks, i)
        animals.append(AnimalPose(animal_id, positions, confidence, views))
    return Pose(
        session=_field(body, "session", str, "a string"),
        trigger_index=_non_negative_int(body, "trigger_index"),
        trigger_time_ns=_non_negative_int(body, "trigger_time_ns"),
        trigger_clock=_field(body, "trigger_clock", str, "a clock name"),
        publish_time_ns=_non_negative_int(body, "publish_time_ns"),
        publish_clock=_field(body, "publish_clock", str, "a clock name"),
        seq=_non_negative_int(body, "seq"),
        animals=tuple(animals),
        received_ns=received_ns,
    )


def decode_meta(payload: bytes) -> StreamMeta:
    """A :class:`StreamMeta` from a ``meta`` body; :class:`MessageError` if it breaks the spec."""
    body = _body(payload, META_TOPIC)
    landmarks = _field(body, "landmarks", list, "an array of landmark names")
    if not landmarks or not all(isinstance(n, str) for n in landmarks):
        raise MessageError(f"field 'landmarks' = {_short(landmarks)}: expected a non-empty array of strings")
    edges = _field(body, "skeleton", list, "an array of [parent, child] pairs")
    for edge in edges:
        if (
            not isinstance(edge, list)
            or len(edge) != 2
            or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < len(landmarks) for i in edge)
        ):
            raise MessageError(f"field 'skeleton' entry {_short(edge)}: expected [parent, child] landmark indices")
    units = _field(body, "units", dict, "a map of unit names")
    clocks = _field(body, "clocks", dict, "a map of clock names")
    interval = _field(body, "meta_interval_s", int | float, "a positive number of seconds")
    if not math.isfinite(interval) or interval <= 0:
        raise MessageError(f"field 'meta_interval_s' = {interval}: expected a positive number of seconds")
    digests = {}
    for name in ("rig_digest", "calibration_digest"):
        value = body.get(name)
        if value is not None and not isinstance(value, str):
            raise MessageError(f"field {name!r} = {_short(value)}: expected a string or nil")
        digests[name] = value
    return StreamMeta(
        landmarks=tuple(landmarks),
        skeleton=tuple((a, b) for a, b in edges),
        units=dict(units),
        clocks=dict(clocks),
        meta_interval_s=float(interval),
        **digests,
    )


def pose_to_json(pose: Pose, landmarks: Sequence[str] = MACAQUE.landmarks) -> dict[str, Any]:
    """A JSON-ready map of a pose (NaN becomes null), as ``oms pose listen --json`` prints it."""

    def clean(values: np.ndarray) -> list[Any]:
        return [None if not math.isfinite(v) else float(v) for v in values.tolist()]

    return {
        "session": pose.session,
        "trigger_index": pose.trigger_index,
        "trigger_time_ns": pose.trigger_time_ns,
        "trigger_clock": pose.trigger_clock,
        "publish_time_ns": pose.publish_time_ns,
        "publish_clock": pose.publish_clock,
        "received_ns": pose.received_ns,
        "seq": pose.seq,
        "landmarks": list(landmarks),
        "animals": [
            {
                "id": a.id,
                "positions": [clean(row) for row in a.positions],
                "confidence": clean(a.confidence),
                "views": a.views.tolist(),
            }
            for a in pose.animals
        ],
    }
