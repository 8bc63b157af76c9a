"""The Node.js client (driven by a Python publisher) and the Lab Streaming Layer outlet."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import time

import numpy as np
import pytest

from inference.stream import Pose, PosePublisher, StreamMeta
from tests.pose_stream_helpers import pattern_animal, pumping

NODE_CLIENT = pathlib.Path(__file__).resolve().parents[1] / "clients" / "node"


@pytest.mark.system
def test_node_client_receives_poses_from_a_python_publisher() -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed (deploy/setup-test-env.sh installs nodejs and npm)")
    if not (NODE_CLIENT / "node_modules" / "zeromq").is_dir():
        pytest.skip("clients/node/node_modules missing: run 'npm ci' in clients/node (deploy/setup-test-env.sh does)")
    with (
        PosePublisher("tcp://127.0.0.1:0", session="node", meta=StreamMeta(meta_interval_s=0.2)) as publisher,
        pumping(publisher, period_s=0.01),
    ):
        result = subprocess.run(
            [node, "--test", "test/"],
            cwd=NODE_CLIENT,
            env={**os.environ, "OMS_POSE_ENDPOINT": publisher.endpoint, "OMS_POSE_COUNT": "30"},
            capture_output=True,
            text=True,
            timeout=90,
        )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert "OMS_NODE_RECEIVED 30" in result.stdout
    assert "# skipped 0" in result.stdout and "# fail 0" in result.stdout


@pytest.mark.system
def test_lsl_outlet_carries_positions_with_labels_and_trigger_times() -> None:
    pylsl = pytest.importorskip("pylsl", reason="pylsl not installed (the 'lsl' extra; CI installs it)")
    from inference.stream.lsl_outlet import LslPoseOutlet

    source_id = f"oms-test-{os.getpid()}-{time.monotonic_ns()}"
    with LslPoseOutlet([0, 5], source_id=source_id) as outlet:
        found = pylsl.resolve_byprop("source_id", source_id, timeout=10)
        assert len(found) == 1
        inlet = pylsl.StreamInlet(found[0])
        inlet.open_stream(timeout=10)
        info = inlet.info(timeout=10)
        assert (info.type(), info.channel_count()) == ("MoCap", 2 * 13 * 4)
        channel = info.desc().child("channels").child("channel")
        labels = []
        while not channel.empty():
            labels.append(channel.child_value("label"))
            channel = channel.next_sibling()
        assert labels[:4] == ["a0_nose_x", "a0_nose_y", "a0_nose_z", "a0_head_x"]
        assert labels[39] == "a5_nose_x" and labels[78] == "a0_nose_conf"
        deadline = time.monotonic() + 10
        while not outlet.have_consumers() and time.monotonic() < deadline:
            time.sleep(0.01)
        trigger_ns = time.time_ns() - 20_000_000  # 20 ms ago
        pose = Pose("s", 4, trigger_ns, "CLOCK_REALTIME", time.time_ns(), "CLOCK_REALTIME", 0, (pattern_animal(4, 5),))
        outlet.push(pose)
        sample, stamp = inlet.pull_sample(timeout=10)
        now = pylsl.local_clock()
    sample = np.asarray(sample)
    assert np.isnan(sample[:39]).all()  # animal 0 absent from this pose
    np.testing.assert_array_equal(sample[39:78].reshape(13, 3), pattern_animal(4).positions)
    assert sample[78 + 13] == pytest.approx(0.5)
    assert 0.015 < now - stamp < 5  # stamped with the trigger time, not the push time


def test_lsl_outlet_rejects_repeated_ids() -> None:
    pytest.importorskip("pylsl", reason="pylsl not installed (the 'lsl' extra; CI installs it)")
    from inference.stream.lsl_outlet import LslPoseOutlet

    with pytest.raises(ValueError, match=r"^animal ids \[1, 1\]: expected at least one, each once$"):
        LslPoseOutlet([1, 1])


@pytest.mark.system
def test_oms_pose_lsl_bridges_the_stream(capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("pylsl", reason="pylsl not installed (the 'lsl' extra; CI installs it)")
    from global_server.cli import main

    with PosePublisher("tcp://127.0.0.1:0", session="lsl") as publisher, pumping(publisher):
        assert main(["pose", "lsl", "--endpoint", publisher.endpoint, "--count", "5", "--animals", "0"]) == 0
    assert "-> LSL stream 'OpenMonkeyStudio pose' (52 channels)" in capsys.readouterr().err
