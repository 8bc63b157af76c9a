"""The pose stream on loopback: meta on subscribe, poses in order, slow and bad peers."""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import pathlib
import threading
import time

import msgpack
import numpy as np
import pytest
import zmq

from global_server.cli import main
from inference.stream import PosePublisher, PoseSubscriber, StreamMeta
from inference.stream.messages import encode_pose
from tests.pose_stream_helpers import pattern_animal, pumping, wait_for_subscribers

pytestmark = pytest.mark.system


@pytest.fixture
def publisher():
    with PosePublisher("tcp://127.0.0.1:0", session="test-session", meta=StreamMeta(meta_interval_s=0.2)) as pub:
        yield pub


def test_meta_on_subscribe_then_periodically(publisher: PosePublisher) -> None:
    with PoseSubscriber(publisher.endpoint) as sub:
        meta = sub.wait_for_meta(timeout_s=5)
        assert meta.landmarks[2] == "neck" and len(meta.skeleton) == 12
        deadline = time.monotonic() + 5
        while sub.status().meta_received < 3 and time.monotonic() < deadline:
            with pytest.raises(TimeoutError):
                sub.receive(timeout_s=0.05)  # no poses: only meta arrives
        assert sub.status().meta_received >= 3
    assert publisher.status().meta_sent >= 3


def test_every_pose_arrives_in_order_with_its_values(publisher: PosePublisher) -> None:
    with PoseSubscriber(publisher.endpoint) as sub:
        wait_for_subscribers(publisher, 1)
        for index in range(200):
            assert publisher.publish(index, 1_000 + index, [pattern_animal(index), pattern_animal(index, 3)])
        poses = [sub.receive(timeout_s=5) for _ in range(200)]
    assert [p.trigger_index for p in poses] == list(range(200))
    assert [p.seq for p in poses] == list(range(200))
    assert poses[5].session == "test-session" and poses[5].trigger_time_ns == 1_005
    np.testing.assert_array_equal(poses[9].animal(3).positions, pattern_animal(9).positions)
    assert poses[0].positions.shape == (2, 13, 3)
    assert all(p.latency_ns is not None and p.latency_ns >= 0 for p in poses)
    status = publisher.status()
    assert (status.published, status.dropped) == (200, 0)


def test_a_subscriber_that_never_reads_loses_messages_and_blocks_no_one(publisher: PosePublisher) -> None:
    context = zmq.Context.instance()
    stalled = context.socket(zmq.SUB)  # subscribes, then never reads
    stalled.setsockopt(zmq.LINGER, 0)
    stalled.setsockopt(zmq.RCVHWM, 10)
    stalled.setsockopt(zmq.RCVBUF, 4096)  # a small TCP window, so its queue at the publisher fills
    stalled.connect(publisher.endpoint)
    stalled.setsockopt(zmq.SUBSCRIBE, b"pose")
    sub = PoseSubscriber(publisher.endpoint, rcvhwm=100_000)
    n = 5000
    received: list[int] = []

    def read() -> None:
        while len(received) < n:
            received.append(sub.receive(timeout_s=10).trigger_index)

    reader = threading.Thread(target=read)
    try:
        wait_for_subscribers(publisher, 2)
        reader.start()
        for index in range(n):
            publisher.publish(index, index, [pattern_animal(index)])
            while index - len(received) > 200 and reader.is_alive():
                time.sleep(0.001)  # the reader keeps up (on a busy machine too); the stalled peer never does
        reader.join(timeout=60)
        assert not reader.is_alive()
        assert received == list(range(n))
        assert sub.status().lost == 0
        # the stalled peer now reads what it kept: its losses show as gaps in seq
        kept = []
        while stalled.poll(500):
            kept.append(msgpack.unpackb(stalled.recv_multipart()[1])["seq"])
        assert 0 < len(kept) < n
        publisher.publish(n, n, [pattern_animal(n)])  # once it reads again, it gets new poses
        assert stalled.poll(5000)
        kept.append(msgpack.unpackb(stalled.recv_multipart()[1])["seq"])
        assert kept[0] == 0 and kept[-1] == n
        gaps = sum(b - a - 1 for a, b in itertools.pairwise(kept))
        assert gaps == n + 1 - len(kept) > 0  # dropped for it alone, visible in seq
        status = publisher.status()
        assert status.published == n + 1 and status.dropped == 0  # the publisher never refused a send
    finally:
        reader.join(timeout=10)
        sub.close()
        stalled.close()


def test_bad_messages_are_counted_logged_and_skipped(caplog: pytest.LogCaptureFixture) -> None:
    context = zmq.Context.instance()
    pub = context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    good = encode_pose("s", 1, 2, 3, 0, [pattern_animal(1)])
    caplog.set_level(logging.WARNING, logger="inference.stream.subscriber")
    try:
        with PoseSubscriber(f"tcp://127.0.0.1:{port}") as sub:
            pose = None
            deadline = time.monotonic() + 10
            while pose is None and time.monotonic() < deadline:  # until the subscription is in place
                pub.send_multipart([b"pose", b"\xc1garbage"])
                pub.send_multipart([b"pose", msgpack.packb({"format": "oms-pose-stream", "version": 9, "type": "pose"})])
                pub.send_multipart([b"pose"])
                pub.send_multipart([b"pose", good])
                with contextlib.suppress(TimeoutError):
                    pose = sub.receive(timeout_s=0.1)
            assert pose is not None and pose.trigger_index == 1
            status = sub.status()
    finally:
        pub.close()
    assert status.rejected >= 3 and status.rejected % 3 == 0
    assert status.last_error == "1 frames: expected 2 (topic, body)"
    messages = [r.getMessage() for r in caplog.records]
    assert any("skipped a bad message" in m and "body is not msgpack" in m for m in messages)
    assert any("field 'version' = 9: this client reads version 1" in m for m in messages)


def test_oms_pose_listen_prints_json_lines(publisher: PosePublisher, capsys: pytest.CaptureFixture) -> None:
    with pumping(publisher):
        assert main(["pose", "listen", "--endpoint", publisher.endpoint, "--count", "3", "--json", "--timeout", "10"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3
    docs = [json.loads(line) for line in lines]
    assert docs[1]["trigger_index"] == docs[0]["trigger_index"] + 1
    assert docs[0]["session"] == "test-session"
    assert docs[0]["animals"][0]["positions"][12] == [None, None, None]
    assert docs[0]["landmarks"][2] == "neck"


def test_oms_pose_listen_takes_the_endpoint_from_the_rig(
    publisher: PosePublisher, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    port = publisher.endpoint.rsplit(":", 1)[1]
    rig = tmp_path / "rig.toml"
    rig.write_text(
        '[defaults.camera]\nbackend = "sim"\n[[host]]\nname = "solo"\naddress = "127.0.0.1"\n'
        '[[camera]]\nname = "cam_1"\nserial = "SIM-1"\nhost = "solo"\n'
        '[trigger]\ndevice = "sim"\nhost = "solo"\n'
        f'[storage]\nvolume = "{tmp_path}"\nencoding = "raw"\n'
        f'[endpoints]\ncontrol = "tcp://127.0.0.1:1"\ntelemetry = "tcp://127.0.0.1:2"\npose_stream = "tcp://*:{port}"\n'
    )
    with pumping(publisher):
        assert main(["pose", "listen", "--rig", str(rig), "--count", "2", "--timeout", "10"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2
    assert "session test-session" in lines[0] and "animal 0: 12/13 landmarks, neck (" in lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--endpoint", "tcp://127.0.0.1:5", "--rig", "r.toml"], "oms pose: error: give --endpoint or --rig, not both"),
        (["--endpoint", "udp://x:5"], "oms pose: error: endpoint 'udp://x:5': expected tcp://HOST:PORT or ipc://PATH"),
        (["--endpoint", "tcp://127.0.0.1:1", "--timeout", "0.2"], "oms pose: error: no pose from tcp://127.0.0.1:1 within 0.2 s"),
    ],
)
def test_oms_pose_listen_operator_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["pose", "listen", *argv]) == 2
    assert capsys.readouterr().err.startswith(message)


def test_oms_pose_listen_rejects_a_bad_count(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["pose", "listen", "--count", "0"])
    assert exit_info.value.code == 2
    assert "argument --count: '0': expected a positive integer" in capsys.readouterr().err


def test_publisher_rejects_bad_input(publisher: PosePublisher) -> None:
    with pytest.raises(ValueError, match=r"^trigger_index -1: expected a non-negative integer$"):
        publisher.publish(-1, 0, [])
    with pytest.raises(ValueError, match=r"^animal ids \[0, 0\]: each animal must appear once$"):
        publisher.publish(0, 0, [pattern_animal(0), pattern_animal(0)])
    with pytest.raises(ValueError, match=r"^pose stream endpoint 'tcp://nowhere:x': cannot bind \(.*\)$"):
        PosePublisher("tcp://nowhere:x")
