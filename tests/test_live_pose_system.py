"""The live-pose path with real processes on loopback: two simulated hosts' live taps
(rendered studio frames), a pose worker per host, the pose server and a subscriber; a
worker killed and restarted, and a malformed detection message on the way."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq

from inference.stream import PoseSubscriber
from tests.live_pose_helpers import small_rig, write_model, write_rig

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 10.0


class Proc:
    """A child process whose stderr is read by a thread (never blocks on a full pipe)."""

    def __init__(self, *argv: str) -> None:
        env = os.environ | {"PYTHONPATH": str(ROOT)}
        self.popen = subprocess.Popen(
            [sys.executable, *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, text: str, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines):
            if self.popen.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"no {text!r} from {self.popen.args}: {self.lines[-10:]}")
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            code = self.popen.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            code = self.popen.wait()
        self._reader.join(timeout=5)
        return code


def _timings(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


def _wait_until(condition, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.system
def test_poses_flow_survive_a_killed_worker_and_a_malformed_message(tmp_path):
    rig = small_rig(8)
    hosts = {"h1": rig.names[:4], "h2": rig.names[4:]}
    pose_stream = f"ipc://{tmp_path}/pose"
    rig_path = write_rig(tmp_path, hosts, rig, pose_stream)
    model = write_model(tmp_path)
    timings = tmp_path / "timings.jsonl"
    calibration = tmp_path / "calibration.toml"
    epoch = str(time.time_ns())  # one trigger line: both hosts publish index k together

    def tap(host: str) -> Proc:
        return Proc("-m", "inference.workers.sim_tap", "--calibration", str(calibration), "--prefix", host,
                    "--cameras", ",".join(hosts[host]), "--directory", str(tmp_path),
                    "--rate-hz", str(RATE_HZ), "--frames", "6", "--seed", "2", "--epoch-wall-ns", epoch)  # fmt: skip

    def worker(host: str) -> Proc:
        return Proc("-m", "global_server.cli", "pose-worker", "--rig", str(rig_path), "--host", host,
                    "--model", str(model), "--tap-dir", str(tmp_path))  # fmt: skip

    procs: list[Proc] = []
    subscriber = None
    try:
        server = Proc("-m", "global_server.cli", "pose-server", "--rig", str(rig_path), "--timings", str(timings),
                      "--worker-timeout", "0.5")  # fmt: skip
        procs.append(server)
        procs += [tap("h1"), tap("h2")]
        workers = {h: worker(h) for h in hosts}
        procs += workers.values()
        subscriber = PoseSubscriber(pose_stream)
        poses = []

        def received(n: int):
            def check() -> bool:
                while (pose := subscriber.try_receive()) is not None:
                    poses.append(pose)
                return len(poses) >= n

            return check

        def both_hosts_since(start: int) -> bool:
            return (
                sum(
                    t["hosts"] == ["h1", "h2"] and t["trigger_index"] > start
                    for t in _timings(timings)
                )
                >= 5
            )

        _wait_until(lambda: both_hosts_since(-1), 60, "poses from both workers")
        _wait_until(received(5), 10, "poses on the stream")

        # Kill one worker outright: poses keep coming, from the other host's views alone.
        workers["h2"].stop(signal.SIGKILL)
        killed_at = max(t["trigger_index"] for t in _timings(timings))
        _wait_until(
            lambda: sum(t["hosts"] == ["h1"] and t["trigger_index"] > killed_at for t in _timings(timings)) >= 5,
            15, "poses from h1 alone",
        )  # fmt: skip

        # A malformed message is counted and dropped; the server keeps going.
        context = zmq.Context.instance()
        push = context.socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 1000)
        push.connect(pose_stream + ".detections")
        push.send(b"\x93not a detection")
        push.close()

        restarted = worker("h2")
        procs.append(restarted)
        back_at = max(t["trigger_index"] for t in _timings(timings))
        _wait_until(
            lambda: both_hosts_since(back_at), 30, "poses from both workers after the restart"
        )
        n_before = len(poses)
        _wait_until(received(n_before + 3), 10, "more poses")

        indices = [p.trigger_index for p in poses]
        assert indices == sorted(set(indices)), "one pose per trigger index, in order"
        for pose in poses:
            (animal,) = pose.animals
            assert animal.views.max() <= 8
            assert (
                pose.trigger_clock == "CLOCK_REALTIME"
                and pose.publish_time_ns >= pose.trigger_time_ns
            )
        by_index = {t["trigger_index"]: t for t in _timings(timings)}
        alone = [p for p in poses if by_index.get(p.trigger_index, {}).get("hosts") == ["h1"]]
        assert all(p.animals[0].views.max() <= 4 for p in alone), (
            "only h1's four views support a pose"
        )
    finally:
        if subscriber is not None:
            subscriber.close()
        codes = {id(p): p.stop() for p in reversed(procs)}
    assert codes[id(server)] == 0, server.lines[-5:]
    summary = server.lines[-1]
    assert "1 malformed messages" in summary, server.lines[-5:]
    assert "fell behind: h1 " in summary and ", h2 " in summary, summary  # the workers' drop counts
    assert "sent" in workers["h1"].lines[-1] and codes[id(workers["h1"])] == 0
    assert any("rejected a detection message" in line for line in server.lines)
