"""The detection messages workers send to the pose server (docs/detections.md).

One msgpack map per message, ``{"format": "oms-detections", "version": 1, "type": ...}``.
Types: ``detections`` (the 2D landmarks of one trigger index from one worker) and
``worker_status`` (a worker's counters, sent about once a second so that the pose server
knows which workers are alive and which cameras each one covers). Receivers check the
size before decoding and every field after; a bad message raises
:class:`DetectionWireError` naming the field, and never reaches triangulation. Unknown
fields are ignored (a newer minor sender stays readable).

Times: ``*_wall_ns`` are ``time.time_ns()`` on the sender's host; ``*_ns`` durations.
Landmark arrays travel as little-endian float32 bytes: 13 x 2 points (full-frame
distorted pixels of the camera, pixel centres at integers) and 13 confidences.

This module stands in for a ``global_server.protocol`` message type until the wire
protocol is merged (the message is a data-plane message on its own PUSH/PULL socket,
not a control request, so it has no reply).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from inference.geometry.skeleton import MACAQUE

FORMAT = "oms-detections"
VERSION = 1
DETECTIONS = "detections"
WORKER_STATUS = "worker_status"
TYPES = (DETECTIONS, WORKER_STATUS)
MAX_MESSAGE_BYTES = 256 * 1024  # 62 views of 13 landmarks are ~9 KiB
MAX_VIEWS = 256
MAX_NAME_CHARS = 64
N_LANDMARKS = MACAQUE.n_landmarks
_POINTS_BYTES = N_LANDMARKS * 2 * 4
_CONFIDENCE_BYTES = N_LANDMARKS * 4


class DetectionWireError(ValueError):
    """A detection message that breaks docs/detections.md; the message names the field."""


@dataclass(frozen=True, eq=False)
class ViewDetection:
    """One camera's landmarks: ``points`` (13, 2) frame pixels, ``confidence`` (13,) in 0..1."""

    camera: str
    points: np.ndarray
    confidence: np.ndarray


@dataclass(frozen=True)
class WorkerTiming:
    """Where a worker's time went for one trigger index (all ns)."""

    tap_ns: int = 0  # host receive of the earliest frame to the worker holding all its frames
    crop_ns: int = 0
    model_ns: int = 0  # preprocess + ONNX Runtime + peaks


@dataclass(frozen=True, eq=False)
class Detections:
    """The 2D detections of one trigger index from one worker.

    ``views`` the cameras the model ran on; ``skipped`` cameras whose frame arrived but
    that cannot see the animal (no crop); ``missing`` cameras of the worker without a
    frame for this index (late, dropped, overwritten). ``receive_wall_ns`` is the
    earliest host receive time of the index's frames on the worker.
    """

    host: str
    worker_id: str
    seq: int
    trigger_index: int
    receive_wall_ns: int
    sent_wall_ns: int
    views: tuple[ViewDetection, ...]
    skipped: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    timing: WorkerTiming = field(default_factory=WorkerTiming)


@dataclass(frozen=True)
class WorkerStatus:
    """A worker's counters: the pose server's liveness and coverage signal."""

    host: str
    worker_id: str
    sent_wall_ns: int
    cameras: tuple[str, ...]
    provider: str
    processed: int  # trigger indices whose detections were sent
    dropped: int  # trigger indices skipped because the worker fell behind
    incomplete: int  # indices sent with at least one camera missing
    send_dropped: int  # messages the socket refused (pose server absent or slow)


# --- encoding ------------------------------------------------------------------------


def _header(kind: str) -> dict[str, Any]:
    return {"format": FORMAT, "version": VERSION, "type": kind}


def encode_detections(message: Detections) -> bytes:
    views = []
    for view in message.views:
        points = np.asarray(view.points, dtype="<f4")
        confidence = np.asarray(view.confidence, dtype="<f4")
        if points.shape != (N_LANDMARKS, 2) or confidence.shape != (N_LANDMARKS,):
            raise ValueError(
                f"view {view.camera!r}: points must be ({N_LANDMARKS}, 2) and confidence "
                f"({N_LANDMARKS},), got {points.shape} and {confidence.shape}"
            )
        views.append(
            {"camera": view.camera, "points": points.tobytes(), "confidence": confidence.tobytes()}
        )
    body = _header(DETECTIONS) | {
        "host": message.host,
        "worker_id": message.worker_id,
        "seq": message.seq,
        "trigger_index": message.trigger_index,
        "receive_wall_ns": message.receive_wall_ns,
        "sent_wall_ns": message.sent_wall_ns,
        "views": views,
        "skipped": list(message.skipped),
        "missing": list(message.missing),
        "timing": {
            "tap_ns": message.timing.tap_ns,
            "crop_ns": message.timing.crop_ns,
            "model_ns": message.timing.model_ns,
        },
    }
    return msgpack.packb(body, use_bin_type=True)


def encode_worker_status(status: WorkerStatus) -> bytes:
    body = _header(WORKER_STATUS) | {
        "host": status.host,
        "worker_id": status.worker_id,
        "sent_wall_ns": status.sent_wall_ns,
        "cameras": list(status.cameras),
        "provider": status.provider,
        "processed": status.processed,
        "dropped": status.dropped,
        "incomplete": status.incomplete,
        "send_dropped": status.send_dropped,
    }
    return msgpack.packb(body, use_bin_type=True)


# --- decoding ------------------------------------------------------------------------


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _get(body: Mapping[str, Any], name: str, where: str = "") -> Any:
    if name not in body:
        raise DetectionWireError(f"detection message: field {where}{name!r} is missing")
    return body[name]


def _int(body: Mapping[str, Any], name: str, where: str = "") -> int:
    value = _get(body, name, where)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**63:
        raise DetectionWireError(
            f"detection message: field {where}{name!r} must be an integer in 0..2**63-1, got {_short(value)}"
        )
    return value


def _name(value: Any, what: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_NAME_CHARS:
        raise DetectionWireError(
            f"detection message: {what} must be a string of 1..{MAX_NAME_CHARS} characters, got {_short(value)}"
        )
    return value


def _names(body: Mapping[str, Any], name: str) -> tuple[str, ...]:
    value = body.get(name, [])
    if not isinstance(value, list | tuple) or len(value) > MAX_VIEWS:
        raise DetectionWireError(
            f"detection message: field {name!r} must be a list of at most {MAX_VIEWS} camera names, got {_short(value)}"
        )
    return tuple(_name(v, f"an entry of {name!r}") for v in value)


def _array(view: Mapping[str, Any], name: str, nbytes: int, index: int) -> np.ndarray:
    raw = _get(view, name, f"views[{index}].")
    if not isinstance(raw, bytes) or len(raw) != nbytes:
        got = f"{len(raw)} bytes" if isinstance(raw, bytes) else type(raw).__name__
        raise DetectionWireError(
            f"detection message: field views[{index}].{name!r} must be {nbytes} bytes of float32, got {got}"
        )
    return np.frombuffer(raw, dtype="<f4").astype(np.float64)


def decode_message(payload: bytes) -> Detections | WorkerStatus:
    """Decode and check one message; :class:`DetectionWireError` naming what is wrong."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise DetectionWireError(
            f"detection message of {len(payload)} bytes exceeds the limit of {MAX_MESSAGE_BYTES}"
        )
    try:
        body = msgpack.unpackb(
            payload, raw=False, strict_map_key=True, max_bin_len=MAX_MESSAGE_BYTES
        )
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise DetectionWireError(
            f"detection message is not msgpack ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(body, dict):
        raise DetectionWireError(
            f"detection message must be a msgpack map, got {type(body).__name__}"
        )
    if body.get("format") != FORMAT:
        raise DetectionWireError(
            f"detection message: field 'format' must be {FORMAT!r}, got {_short(body.get('format'))}"
        )
    if body.get("version") != VERSION:
        raise DetectionWireError(
            f"detection message: field 'version' must be {VERSION}, got {_short(body.get('version'))}"
        )
    kind = body.get("type")
    if kind == DETECTIONS:
        return _decode_detections(body)
    if kind == WORKER_STATUS:
        return _decode_status(body)
    raise DetectionWireError(
        f"detection message: field 'type' must be one of {', '.join(TYPES)}, got {_short(kind)}"
    )


def _decode_detections(body: Mapping[str, Any]) -> Detections:
    raw_views = _get(body, "views")
    if not isinstance(raw_views, list) or len(raw_views) > MAX_VIEWS:
        raise DetectionWireError(
            f"detection message: field 'views' must be a list of at most {MAX_VIEWS} views, got {_short(raw_views)}"
        )
    views = []
    seen: set[str] = set()
    for i, view in enumerate(raw_views):
        if not isinstance(view, dict):
            raise DetectionWireError(
                f"detection message: views[{i}] must be a map, got {type(view).__name__}"
            )
        camera = _name(_get(view, "camera", f"views[{i}]."), f"views[{i}].'camera'")
        if camera in seen:
            raise DetectionWireError(
                f"detection message: camera {camera!r} appears twice in 'views'"
            )
        seen.add(camera)
        points = _array(view, "points", _POINTS_BYTES, i).reshape(N_LANDMARKS, 2)
        confidence = _array(view, "confidence", _CONFIDENCE_BYTES, i)
        finite = confidence[np.isfinite(confidence)]
        if finite.size and (finite.min() < 0 or finite.max() > 1):
            raise DetectionWireError(
                f"detection message: views[{i}].'confidence' must lie in 0..1, got {finite.min():.3g}..{finite.max():.3g}"
            )
        views.append(ViewDetection(camera, points, confidence))
    timing_body = body.get("timing", {})
    if not isinstance(timing_body, dict):
        raise DetectionWireError(
            f"detection message: field 'timing' must be a map, got {_short(timing_body)}"
        )
    timing = WorkerTiming(
        **{
            k: _int(timing_body, k, "timing.")
            for k in ("tap_ns", "crop_ns", "model_ns")
            if k in timing_body
        }
    )
    return Detections(
        host=_name(_get(body, "host"), "field 'host'"),
        worker_id=_name(_get(body, "worker_id"), "field 'worker_id'"),
        seq=_int(body, "seq"),
        trigger_index=_int(body, "trigger_index"),
        receive_wall_ns=_int(body, "receive_wall_ns"),
        sent_wall_ns=_int(body, "sent_wall_ns"),
        views=tuple(views),
        skipped=_names(body, "skipped"),
        missing=_names(body, "missing"),
        timing=timing,
    )


def _decode_status(body: Mapping[str, Any]) -> WorkerStatus:
    provider = _get(body, "provider")
    if not isinstance(provider, str) or len(provider) > 200:
        raise DetectionWireError(
            f"detection message: field 'provider' must be a string, got {_short(provider)}"
        )
    return WorkerStatus(
        host=_name(_get(body, "host"), "field 'host'"),
        worker_id=_name(_get(body, "worker_id"), "field 'worker_id'"),
        sent_wall_ns=_int(body, "sent_wall_ns"),
        cameras=_names(body, "cameras"),
        provider=provider,
        processed=_int(body, "processed"),
        dropped=_int(body, "dropped"),
        incomplete=_int(body, "incomplete"),
        send_dropped=_int(body, "send_dropped"),
    )


def views_to_arrays(
    views: Sequence[ViewDetection], camera_names: Sequence[str]
) -> tuple[np.ndarray, np.ndarray]:
    """(points (V, 13, 2), confidence (V, 13)) in ``camera_names`` order, NaN where absent."""
    index = {name: i for i, name in enumerate(camera_names)}
    points = np.full((len(camera_names), N_LANDMARKS, 2), math.nan)
    confidence = np.full((len(camera_names), N_LANDMARKS), math.nan)
    for view in views:
        i = index[view.camera]
        points[i] = view.points
        confidence[i] = view.confidence
    return points, confidence
