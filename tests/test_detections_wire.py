"""Detection messages (docs/detections.md): round trip, and every kind of bad message."""

import msgpack
import numpy as np
import pytest

from inference.live.detections_wire import (
    MAX_MESSAGE_BYTES,
    Detections,
    DetectionWireError,
    ViewDetection,
    WorkerStatus,
    WorkerTiming,
    decode_message,
    encode_detections,
    encode_worker_status,
    views_to_arrays,
)


def _message(**overrides) -> Detections:
    rng = np.random.default_rng(0)
    views = (
        ViewDetection("cam_1", rng.uniform(0, 1280, (13, 2)), rng.uniform(0, 1, 13)),
        ViewDetection("cam_2", rng.uniform(0, 1280, (13, 2)), rng.uniform(0, 1, 13)),
    )
    fields = dict(host="h1", worker_id="h1-1", seq=3, trigger_index=41, receive_wall_ns=10**18,
                  sent_wall_ns=10**18 + 5, views=views, skipped=("cam_3",), missing=("cam_4",),
                  timing=WorkerTiming(tap_ns=1, crop_ns=2, model_ns=3))  # fmt: skip
    return Detections(**(fields | overrides))


def _body(message: Detections | None = None) -> dict:
    return msgpack.unpackb(encode_detections(message or _message()))


def test_detections_round_trip_in_float32():
    message = _message()
    decoded = decode_message(encode_detections(message))
    assert isinstance(decoded, Detections)
    assert (decoded.host, decoded.seq, decoded.trigger_index) == ("h1", 3, 41)
    assert decoded.skipped == ("cam_3",) and decoded.missing == ("cam_4",)
    assert decoded.timing == WorkerTiming(1, 2, 3)
    for sent, got in zip(message.views, decoded.views, strict=True):
        assert got.camera == sent.camera
        np.testing.assert_allclose(got.points, sent.points, rtol=1e-6)
        np.testing.assert_allclose(got.confidence, sent.confidence, rtol=1e-6)


def test_worker_status_round_trip():
    status = WorkerStatus("h2", "h2-9", 7, ("cam_5", "cam_6"), "CUDAExecutionProvider", 10, 2, 1, 0)
    assert decode_message(encode_worker_status(status)) == status


def test_views_to_arrays_puts_nan_where_a_camera_has_no_view():
    points, confidence = views_to_arrays(_message().views, ["cam_0", "cam_2", "cam_1"])
    assert points.shape == (3, 13, 2) and confidence.shape == (3, 13)
    assert np.isnan(points[0]).all() and np.isnan(confidence[0]).all()
    assert np.isfinite(points[1:]).all()


def test_unknown_fields_are_ignored():
    body = _body() | {"from_the_future": [1, 2]}
    assert decode_message(msgpack.packb(body)).trigger_index == 41


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda b: b.pop("trigger_index"), "^detection message: field 'trigger_index' is missing$"),
        (
            lambda b: b.update(trigger_index=-1),
            "^detection message: field 'trigger_index' must be an integer in 0..2\\*\\*63-1, got -1$",
        ),
        (
            lambda b: b.update(trigger_index="7"),
            "^detection message: field 'trigger_index' must be an integer .*, got '7'$",
        ),
        (
            lambda b: b.update(type="poses"),
            "^detection message: field 'type' must be one of detections, worker_status, got 'poses'$",
        ),
        (lambda b: b.update(version=2), "^detection message: field 'version' must be 1, got 2$"),
        (
            lambda b: b.update(format="json"),
            "^detection message: field 'format' must be 'oms-detections', got 'json'$",
        ),
        (
            lambda b: b["views"][1].update(points=b"\0" * 8),
            r"^detection message: field views\[1\].'points' must be 104 bytes of float32, got 8 bytes$",
        ),
        (
            lambda b: b["views"][0].update(confidence=[0.5] * 13),
            r"^detection message: field views\[0\].'confidence' must be 52 bytes of float32, got list$",
        ),
        (
            lambda b: b["views"][1].update(camera="cam_1"),
            "^detection message: camera 'cam_1' appears twice in 'views'$",
        ),
        (
            lambda b: b["views"][0].update(camera=""),
            r"^detection message: views\[0\].'camera' must be a string of 1..64 characters, got ''$",
        ),
        (
            lambda b: b["views"][0].update(confidence=np.full(13, 2.0, "<f4").tobytes()),
            r"^detection message: views\[0\].'confidence' must lie in 0..1, got 2..2$",
        ),
        (
            lambda b: b.update(views="all"),
            "^detection message: field 'views' must be a list of at most 256 views, got 'all'$",
        ),
        (
            lambda b: b.update(missing=[1]),
            "^detection message: an entry of 'missing' must be a string of 1..64 characters, got 1$",
        ),
    ],
)
def test_a_bad_field_is_named(change, message):
    body = _body()
    change(body)
    with pytest.raises(DetectionWireError, match=message):
        decode_message(msgpack.packb(body))


def test_garbage_oversize_and_non_maps_are_rejected():
    with pytest.raises(DetectionWireError, match=r"^detection message is not msgpack"):
        decode_message(b"\xc1\xc1\xc1")
    with pytest.raises(
        DetectionWireError, match=r"^detection message must be a msgpack map, got list$"
    ):
        decode_message(msgpack.packb([1, 2]))
    with pytest.raises(
        DetectionWireError,
        match=rf"^detection message of {MAX_MESSAGE_BYTES + 1} bytes exceeds the limit of {MAX_MESSAGE_BYTES}$",
    ):
        decode_message(b"\0" * (MAX_MESSAGE_BYTES + 1))


def test_encoding_a_view_of_the_wrong_shape_is_refused():
    bad = _message(views=(ViewDetection("cam_1", np.zeros((12, 2)), np.zeros(12)),))
    with pytest.raises(
        ValueError,
        match=r"^view 'cam_1': points must be \(13, 2\) and confidence \(13,\), got \(12, 2\) and \(12,\)$",
    ):
        encode_detections(bad)
