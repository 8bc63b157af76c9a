"""The parts of ``oms demo`` that stand alone: the process group, the pose scorer, the
local server's rendered sim source and the sim rig's demo settings."""

from __future__ import annotations

import os
import pathlib
import signal
import sys
import time

import numpy as np
import pytest

from acquisition.local_server.sim_cameras import rendered_source_for
from acquisition.rig_model import SimSource, TriggerDevice
from acquisition.rigfile import ConfigError, load_rig_file
from acquisition.studio import RenderedFrameSource, simulate_scene
from acquisition.studio.sim_rig import write_sim_rig
from global_server.demo_processes import ChildExited, ProcessGroup
from global_server.demo_score import DemoScorer, percentiles_ms
from inference.geometry import Rig
from inference.geometry.calibration_file import load_calibration
from inference.stream.messages import AnimalPose, Pose
from trigger.observe import Pulse

J = 13


def _pose(k: int, positions: np.ndarray, received_ns: int) -> Pose:
    animal = AnimalPose(0, positions, np.ones(J, np.float32), np.full(J, 3, np.uint8))
    return Pose("s", k, 0, "CLOCK_REALTIME", 0, "CLOCK_REALTIME", k, (animal,), received_ns)


def test_scorer_compares_each_pose_with_its_scene_frame_and_times_it_from_its_pulse() -> None:
    truth = np.zeros((4, J, 3))
    truth[:, :, 0] = np.arange(4)[:, None]  # frame f sits at x = f
    scorer = DemoScorer(truth, wall_minus_monotonic_ns=1_000)
    scorer.on_pulse(Pulse(0, 10_000))
    scorer.on_pulse(Pulse(5, 20_000))
    estimate = truth[1].copy()
    estimate[:, 1] += 0.01  # 1 cm off at every landmark
    estimate[12] = np.nan  # the tail unknown
    scorer.on_pose(_pose(5, estimate, received_ns=21_000 + 3_000_000))  # index 5 shows frame 5 % 4 = 1
    far = truth[2] + [0.0, 0.0, 0.05]
    scorer.on_pose(_pose(2, far, received_ns=0))  # no pulse heard for index 2: no latency
    s = scorer.summary()
    assert s["poses_published"] == 2
    assert s["per_landmark_median_error_m"]["nose"] == pytest.approx(0.03)
    assert s["per_landmark_median_error_m"]["tail"] == pytest.approx(0.05)
    assert s["landmarks_missing"] == 1
    assert s["latency_ms"] == {"p50": 3.0, "p99": 3.0}
    assert scorer.edge_wall_ns(5) == 21_000


def test_scorer_refuses_ground_truth_of_the_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"ground truth must be \(frames, 13, 3\), got \(4, 12, 3\)"):
        DemoScorer(np.zeros((4, 12, 3)))


def test_percentiles_of_nothing_are_none() -> None:
    assert percentiles_ms([]) == {"p50": None, "p99": None}
    assert percentiles_ms([1_000_000, 3_000_000]) == {"p50": 2.0, "p99": 2.98}


def test_process_group_stops_every_child_and_names_one_that_died(tmp_path: pathlib.Path) -> None:
    group = ProcessGroup(tmp_path / "logs")
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    a, b = group.spawn("a", sleeper), group.spawn("b", sleeper)
    assert os.getpgid(a.process.pid) == os.getpgid(b.process.pid) == a.process.pid == group.pgid
    group.check_alive()
    c = group.spawn("c", [sys.executable, "-c", "print('it broke'); raise SystemExit(3)"])
    c.process.wait(30)
    with pytest.raises(ChildExited, match=r"(?s)c exited with status 3 \(log .*c\.log\):\nit broke"):
        group.check_alive()
    assert group.stop() == []
    assert [ch.process.returncode for ch in (a, b)] == [-signal.SIGTERM, -signal.SIGTERM]
    with pytest.raises(ProcessLookupError):
        os.killpg(group.pgid, 0)


def test_process_group_kills_a_child_that_ignores_sigterm(tmp_path: pathlib.Path, monkeypatch) -> None:
    monkeypatch.setattr("global_server.demo_processes.STOP_WAIT_S", 1.0)
    group = ProcessGroup(tmp_path)
    code = "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"
    stubborn = group.spawn("stubborn", [sys.executable, "-c", code])
    deadline = time.monotonic() + 30
    while "up" not in stubborn.log_path.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert group.stop() == ["stubborn"]
    assert stubborn.process.returncode == -signal.SIGKILL


@pytest.fixture(scope="module")
def render_rig(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("render-rig")
    files = write_sim_rig(out, 4, 2, source=SimSource.RENDER, trigger=TriggerDevice.AGILENT_33120A,
                          rate_hz=5.0, downscale=8, scene_frames=2, scene_seed=3)  # fmt: skip
    return files


def test_sim_rig_writes_the_demo_settings(render_rig) -> None:
    rig = render_rig.rig
    assert rig.trigger.config.rate_hz == 5.0
    assert {(c.settings.width, c.settings.height, c.scene_frames, c.scene_seed) for c in rig.cameras} == {(160, 128, 2, 3)}
    assert load_calibration(render_rig.calibration_path)[0].size == (160, 128)
    with pytest.raises(ValueError, match="downscale must be an integer >= 1, got 0"):
        write_sim_rig(render_rig.rig_path.parent / "x", 4, 2, downscale=0)


def test_the_local_server_renders_its_own_views_of_the_seeded_scene_ahead(render_rig) -> None:
    rig = render_rig.rig
    source = rendered_source_for(rig, "local2", [3, 4])
    calibration = Rig(load_calibration(render_rig.calibration_path))
    reference = RenderedFrameSource(simulate_scene(2, seed=3), calibration)
    for device_index, position in ((2, 2), (3, 3)):  # SIM-0003 is cam_3
        for k in (0, 1, 2):  # exposure 2 replays scene frame 0
            assert np.array_equal(source.frame(device_index, k), reference.frame(position, k % 2))
    with pytest.raises(ValueError, match=r"prerendered frame source has no view 0; it rendered \[2, 3\]"):
        source.frame(0, 0)
    assert rendered_source_for(load_rig_file(_pattern_copy(render_rig.rig_path)), "local1", [1, 2]) is None


def _pattern_copy(rig_path: pathlib.Path) -> pathlib.Path:
    copy = rig_path.with_name("pattern.toml")
    copy.write_text(rig_path.read_text().replace('source = "render"', 'source = "pattern"'))
    return copy


def test_rendered_cameras_must_have_their_calibrated_size(render_rig) -> None:
    path = render_rig.rig_path.with_name("wrong-size.toml")
    path.write_text(render_rig.rig_path.read_text().replace("width = 160", "width = 320"))
    with pytest.raises(ValueError, match=r"sim camera 'cam_1' is 320x128 but its calibration is 160x128"):
        rendered_source_for(load_rig_file(path), "local1", [1, 2])


def test_scene_frames_is_range_checked(render_rig) -> None:
    path = render_rig.rig_path.with_name("bad-frames.toml")
    path.write_text(render_rig.rig_path.read_text().replace("scene_frames = 2", "scene_frames = 0"))
    with pytest.raises(ConfigError, match="scene_frames"):
        load_rig_file(path)
