"""Worker and pose server in one process: pixels back in the frame, dropped indices,
triangulation from partial views with the supporting views flagged."""

import time

import numpy as np
import pytest
import zmq

from acquisition.livetap import LiveTapReader, LiveTapWriter
from acquisition.studio import simulate_scene
from inference.geometry import MACAQUE
from inference.live.detections_wire import (
    Detections,
    ViewDetection,
    decode_message,
    encode_detections,
)
from inference.live.pose_server import PoseServer, PoseServerConfig
from inference.stream import PoseSubscriber
from inference.workers import PoseWorker, WorkerConfig
from inference.workers.crop_plan import AnimalEstimate, crop_window
from tests.live_pose_helpers import small_rig, write_model


@pytest.fixture
def detections(tmp_path):
    context = zmq.Context.instance()
    pull = context.socket(zmq.PULL)
    pull.setsockopt(zmq.LINGER, 0)
    endpoint = f"ipc://{tmp_path}/det"
    pull.bind(endpoint)
    yield endpoint, pull
    pull.close()


def _received(pull, timeout_ms=2000):
    messages = []
    while pull.poll(timeout_ms):
        message = decode_message(pull.recv())
        if isinstance(message, Detections):
            messages.append(message)
        timeout_ms = 100
    return messages


def _worker(tmp_path, rig, endpoint, **kwargs) -> PoseWorker:
    config = WorkerConfig(host="h1", cameras=tuple(rig), model_path=write_model(tmp_path), detections_endpoint=endpoint,
                          tap_prefix="t", tap_directory=str(tmp_path), **kwargs)  # fmt: skip
    return PoseWorker(config)


def test_peaks_come_back_in_full_frame_pixels(tmp_path, detections):
    endpoint, pull = detections
    rig = small_rig(2)
    camera = rig[0]
    centre = camera.center + camera.rotation.T @ np.array([0.05, -0.03, 2.5])
    estimate = AnimalEstimate(centre, 0.7, "masks", 0)
    box = crop_window(camera, estimate, 1.3)
    image = np.zeros((128, 160), dtype=np.uint8)
    spot = np.array([box.x0 + 0.7 * box.side, box.y0 + 0.3 * box.side])
    x, y = spot.astype(int)
    image[y - 2 : y + 3, x - 2 : x + 3] = 255
    worker = _worker(tmp_path, rig.subset([camera.name]), endpoint)
    with LiveTapWriter("t", camera.name, slot_bytes=image.size, directory=tmp_path) as writer:
        writer.publish(
            0,
            image,
            pixel_format="Mono8",
            width=160,
            height=128,
            stride=160,
            host_receive_ns=time.monotonic_ns(),
        )
        with LiveTapReader("t", [camera.name], directory=tmp_path) as reader:
            worker._estimate = AnimalEstimate(
                centre, 0.7, "pose", 0
            )  # tracking: crops from this estimate
            sent = worker.process(0, reader.gather(0, timeout_s=0.1))
    worker.close()
    (view,) = sent.views
    cell = box.side / 4  # the bright-spot model's 8-pixel cells of a 32-pixel crop, in frame pixels
    assert np.abs(view.points - spot).max() <= cell
    (got,) = _received(pull)
    assert got.trigger_index == 0 and got.views[0].camera == camera.name


def test_a_worker_that_fell_behind_drops_whole_indices_and_jumps_to_the_newest(
    tmp_path, detections
):
    endpoint, pull = detections
    rig = small_rig(2)
    frames = np.zeros((2, 128, 160), dtype=np.uint8)
    worker = _worker(tmp_path, rig, endpoint, max_behind=2)
    writers = [
        LiveTapWriter("t", n, slot_bytes=frames[0].size, directory=tmp_path) for n in rig.names
    ]

    def publish(k):
        for writer, image in zip(writers, frames, strict=True):
            writer.publish(
                k,
                image,
                pixel_format="Mono8",
                width=160,
                height=128,
                stride=160,
                host_receive_ns=time.monotonic_ns(),
            )

    try:
        for k in range(4):
            publish(k)
        worker.run(max_indices=1)  # starts at the newest: 3
        for k in range(4, 11):  # the worker is away for 7 indices; the writer never waits for it
            publish(k)
        worker.run(max_indices=1)
        status = worker.status()
    finally:
        worker.close()
        for writer in writers:
            writer.close()
    assert [m.trigger_index for m in _received(pull)] == [3, 10]
    assert (status.processed, status.dropped) == (2, 6)


def test_the_server_triangulates_partial_views_and_flags_the_supporting_ones(tmp_path):
    rig = small_rig(8)
    truth = simulate_scene(3, seed=5).points3d[:, 0]
    server = PoseServer(PoseServerConfig(rig=rig, detections_endpoint=f"ipc://{tmp_path}/det",
                                         pose_stream_endpoint=f"ipc://{tmp_path}/pose", deadline_ms=20))  # fmt: skip
    subscriber = PoseSubscriber(f"ipc://{tmp_path}/pose")
    try:
        subscriber_ready = time.monotonic() + 5
        while server.publisher.status().subscriptions == 0 and time.monotonic() < subscriber_ready:
            time.sleep(0.01)
        for k in range(3):
            pixels = rig.project(truth[k])  # (8, 13, 2)
            views = tuple(
                ViewDetection(rig.names[v], pixels[v], np.full(13, 0.9)) for v in range(4)
            )
            message = Detections("h1", "h1-1", k, k, time.time_ns(), time.time_ns(), views)
            server.handle(encode_detections(message))  # h1 alone is live: finished at once
        poses = [subscriber.receive(5.0) for _ in range(3)]
        status = server.status()
    finally:
        subscriber.close()
        server.close()
    assert [p.trigger_index for p in poses] == [0, 1, 2]
    for k, pose in enumerate(poses):
        animal = pose.animals[0]
        seen = animal.views > 0
        assert seen.sum() >= 10 and animal.views.max() <= 4
        np.testing.assert_allclose(animal.positions[seen], truth[k][seen], atol=0.01)
        np.testing.assert_allclose(animal.confidence[seen], 0.9, atol=1e-6)
    assert status.published == 3 and status.complete == 3
    assert animal.positions.shape == (MACAQUE.n_landmarks, 3)


def test_the_server_counts_a_detection_for_an_unknown_camera_as_malformed(tmp_path, caplog):
    rig = small_rig(2)
    server = PoseServer(PoseServerConfig(rig=rig, detections_endpoint=f"ipc://{tmp_path}/det",
                                         pose_stream_endpoint=f"ipc://{tmp_path}/pose"))  # fmt: skip
    try:
        views = (ViewDetection("cam_99", np.zeros((13, 2)), np.ones(13)),)
        server.handle(encode_detections(Detections("h1", "h1-1", 0, 0, 0, 0, views)))
        server.handle(b"garbage")
        assert server.status().malformed == 2
    finally:
        server.close()
    assert "camera 'cam_99' is not in the calibration" in caplog.text
