"""``oms infer`` over a recorded session of the simulated studio: outputs, shards, resuming, bad input."""

from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest

from global_server import cli
from inference.geometry import Rig
from inference.offline import (
    Checkpoint,
    InferSettings,
    SessionFrames,
    anipose_columns,
    checkpoint_folder,
    load_npz,
    parse_shard,
    plan,
    run,
    run_identity,
)
from tests.infer_helpers import (
    GAP,
    N_CAMERAS,
    N_FRAMES,
    GroundTruthDetector,
    record_session,
    tiny_model,
)

CHUNK = 4  # 12 trigger indices: 3 chunks


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("infer")
    session = record_session(root)
    model = tiny_model(root / "tiny.onnx")
    return session, model


def infer_args(recorded, out: pathlib.Path, *extra: str) -> list[str]:
    session, model = recorded
    return ["infer", str(session.folder), "--model", str(model), "--calibration", str(session.calibration),
            "-o", str(out), "--chunk-size", str(CHUNK), *extra]  # fmt: skip


def assert_same_poses(a, b) -> None:
    for key in ("trigger_index", "points3d", "n_views", "confidence", "reprojection_error"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_infer_writes_poses_with_an_animal_axis_and_the_anipose_csv(recorded, tmp_path) -> None:
    out, table_csv = tmp_path / "poses.npz", tmp_path / "poses.csv"
    assert cli.main(infer_args(recorded, out, "--csv", str(table_csv))) == 0
    poses = load_npz(out)
    assert poses.points3d.shape == (N_FRAMES, 1, 13, 3)
    assert poses.n_views.shape == poses.confidence.shape == (N_FRAMES, 1, 13)
    np.testing.assert_array_equal(poses.trigger_index, np.arange(N_FRAMES))
    assert poses.camera_names == tuple(recorded[0].rig.names)
    assert poses.info["shard"] == "1/1" and poses.info["chunk_size"] == CHUNK
    assert not checkpoint_folder(out).exists()  # removed once the output is written
    # A point is where at least two views support it, and nowhere else.
    fitted = np.isfinite(poses.points3d).all(axis=-1)
    assert fitted.any()
    np.testing.assert_array_equal(fitted, poses.n_views >= 2)
    assert np.all(poses.n_views <= N_CAMERAS)
    with open(table_csv, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == anipose_columns(poses.landmarks)
    assert rows[0][:6] == ["nose_x", "nose_y", "nose_z", "nose_error", "nose_ncams", "nose_score"]
    assert rows[0][-13:] == [*(f"M_{i}{j}" for i in range(3) for j in range(3)), "center_0", "center_1",
                             "center_2", "fnum"]  # fmt: skip
    assert len(rows) == 1 + N_FRAMES
    header = rows[0]
    for r, row in enumerate(rows[1:]):
        values = dict(zip(header, row, strict=True))
        assert int(values["fnum"]) == r
        assert [float(values[f"M_{i}{j}"]) for i in range(3) for j in range(3)] == list(
            np.eye(3).ravel()
        )
        assert [float(values[f"center_{i}"]) for i in range(3)] == [0.0, 0.0, 0.0]
        for j, name in enumerate(poses.landmarks):
            if fitted[r, 0, j]:
                assert float(values[f"{name}_x"]) == poses.points3d[r, 0, j, 0]
                assert float(values[f"{name}_ncams"]) == poses.n_views[r, 0, j]
                assert float(values[f"{name}_score"]) == poses.confidence[r, 0, j]
            else:
                assert values[f"{name}_x"] == values[f"{name}_ncams"] == ""


def test_shards_merged_equal_one_unsharded_run(recorded, tmp_path) -> None:
    whole = tmp_path / "whole.npz"
    assert cli.main(infer_args(recorded, whole, "--csv", str(tmp_path / "whole.csv"))) == 0
    shards = []
    for i in (1, 2, 3, 4):  # 4 shards of 3 chunks: one shard is empty
        shards.append(tmp_path / f"shard{i}.npz")
        assert cli.main(infer_args(recorded, shards[-1], "--shard", f"{i}/4")) == 0
    parts = [load_npz(p) for p in shards]
    assert sum(p.n_frames for p in parts) == N_FRAMES and min(p.n_frames for p in parts) == 0
    merged = tmp_path / "merged.npz"
    status = cli.main(["infer", "merge", *map(str, reversed(shards)), "-o", str(merged),
                       "--csv", str(tmp_path / "merged.csv")])  # fmt: skip
    assert status == 0
    assert_same_poses(load_npz(merged), load_npz(whole))
    assert load_npz(merged).info == load_npz(whole).info
    assert (tmp_path / "merged.csv").read_text() == (tmp_path / "whole.csv").read_text()


def test_merge_refuses_missing_or_foreign_shards(recorded, tmp_path, capsys) -> None:
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert cli.main(infer_args(recorded, a, "--shard", "1/3")) == 0
    assert cli.main(infer_args(recorded, b, "--shard", "3/3", "--refine")) == 0
    capsys.readouterr()
    assert cli.main(["infer", "merge", str(a), "-o", str(tmp_path / "m.npz")]) == 2
    assert "shards 2/3, 3/3 are missing (got 1 of 3)" in capsys.readouterr().err
    assert cli.main(["infer", "merge", str(a), str(b), "-o", str(tmp_path / "m.npz")]) == 2
    assert f"{b}: of another run than {a} (differs in refine)" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_a_killed_run_resumes_from_its_finished_chunks(recorded, tmp_path) -> None:
    session, _ = recorded
    settings = InferSettings(chunk_size=CHUNK)
    out = tmp_path / "poses.npz"
    with SessionFrames(session.folder, Rig.load(session.calibration)) as frames:
        the_plan = plan(frames, parse_shard("1/1"), CHUNK)
        identity = run_identity(frames, the_plan, settings, {"model_sha256": "truth"})

        class Killed(Exception):
            pass

        done = []

        def kill_after_first_chunk(n: int) -> None:  # killed inside the second chunk
            done.append(n)
            if sum(done) > CHUNK + 1:
                raise Killed

        first = GroundTruthDetector(session.scene)
        with pytest.raises(Killed):
            run(
                frames,
                first,
                the_plan,
                settings,
                Checkpoint(checkpoint_folder(out), identity),
                kill_after_first_chunk,
            )
        assert len(list(checkpoint_folder(out).glob("chunk-*.npz"))) == 1
        resumed_detector = GroundTruthDetector(session.scene)
        resumed_progress: list[int] = []
        resumed = run(
            frames,
            resumed_detector,
            the_plan,
            settings,
            Checkpoint(checkpoint_folder(out), identity),
            resumed_progress.append,
        )
        clean_detector = GroundTruthDetector(session.scene)
        clean = run(
            frames,
            clean_detector,
            the_plan,
            settings,
            Checkpoint(tmp_path / "clean.partial", identity),
        )
    assert_same_poses(resumed, clean)
    assert 0 < resumed_detector.calls < clean_detector.calls  # the finished chunk was not redone
    assert resumed_progress == [CHUNK] + [1] * (
        N_FRAMES - CHUNK
    )  # the bar: the kept chunk, then each index
    # Another run onto the same checkpoint is refused, naming what differs.
    with SessionFrames(session.folder, Rig.load(session.calibration)) as frames:
        other = run_identity(frames, the_plan, settings, {"model_sha256": "another"})
    with pytest.raises(
        ValueError, match=r"is the checkpoint of another run \(it differs in model_sha256\)"
    ):
        Checkpoint(checkpoint_folder(out), other).open()


def test_the_pipeline_recovers_the_true_pose_from_true_detections(recorded) -> None:
    """Reading, view order, the gap record, triangulation and the table, with a detector that is exact."""
    session, _ = recorded
    settings = InferSettings(chunk_size=CHUNK)
    with SessionFrames(session.folder, Rig.load(session.calibration)) as frames:
        views = frames.views(GAP[1])
        assert views[frames.camera_names.index(GAP[0])] is None  # the missed pulse is no view
        the_plan = plan(frames, parse_shard("1/1"), CHUNK)
        checkpoint = Checkpoint(
            pathlib.Path(session.folder.parent / "truth.partial"), {"model_sha256": "truth"}
        )
        poses = run(frames, GroundTruthDetector(session.scene), the_plan, settings, checkpoint)
    truth = session.scene.points3d
    seen = poses.n_views >= 2
    assert seen.mean() > 0.9
    assert np.max(np.linalg.norm(poses.points3d - truth, axis=-1)[seen]) < 1e-6
    assert np.nanmax(poses.reprojection_error) < 1e-3
    np.testing.assert_array_equal(poses.confidence[seen], 0.9)


@pytest.mark.parametrize("shard", ["3/2", "0/0", "0/3", "two/4", "1"])
def test_bad_shard_is_refused(recorded, tmp_path, capsys, shard) -> None:
    assert cli.main(infer_args(recorded, tmp_path / "p.npz", "--shard", shard)) == 2
    err = capsys.readouterr().err
    assert f"--shard: shard must be I/N with 1 <= I <= N (for example 2/8), got {shard!r}" in err


def test_an_existing_output_is_never_replaced(recorded, tmp_path, capsys) -> None:
    out = tmp_path / "p.npz"
    out.write_bytes(b"precious")
    assert cli.main(infer_args(recorded, out)) == 2
    assert f"output {out} exists; remove it or choose another path" in capsys.readouterr().err
    assert out.read_bytes() == b"precious"


def test_a_session_folder_missing_its_index_is_refused(recorded, tmp_path, capsys) -> None:
    import shutil

    session, model = recorded
    broken = tmp_path / "broken"
    shutil.copytree(session.folder, broken)
    (broken / "cameras" / "cam_3" / "index.omsi").unlink()
    args = ["infer", str(broken), "--model", str(model), "--calibration", str(session.calibration),
            "-o", str(tmp_path / "p.npz")]  # fmt: skip
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "index.omsi" in err and "cam_3" in err


def test_a_model_breaking_the_contract_is_refused(recorded, tmp_path, capsys) -> None:
    session, _ = recorded
    bad = tiny_model(tmp_path / "bad.onnx", output_name="maps")
    args = ["infer", str(session.folder), "--model", str(bad), "--calibration", str(session.calibration),
            "-o", str(tmp_path / "p.npz")]  # fmt: skip
    assert cli.main(args) == 2
    assert "model's first output must be 'heatmaps', got ['maps']" in capsys.readouterr().err
    assert not (tmp_path / "p.npz").exists()


def test_a_session_without_a_recorded_calibration_needs_one(recorded, tmp_path, capsys) -> None:
    session, model = recorded
    args = ["infer", str(session.folder), "--model", str(model), "-o", str(tmp_path / "p.npz")]
    assert cli.main(args) == 2
    assert (
        "no calibration recorded in session-manifest.json; pass --calibration CAL.toml"
        in capsys.readouterr().err
    )


def test_the_shipped_demo_model_finds_the_simulated_macaque(tmp_path) -> None:
    """The whole command with the demo model on 640 x 512 views (what it was trained at):
    locking on (foreground; the tiled coarse pass where the resting animal is in the
    background), tracking, triangulation."""
    from inference.model import DEMO_MODEL_PATH

    session = record_session(tmp_path, downscale=2, n_frames=8)
    out = tmp_path / "poses.npz"
    args = ["infer", str(session.folder), "--model", str(DEMO_MODEL_PATH), "--calibration",
            str(session.calibration), "-o", str(out), "--chunk-size", "4"]  # fmt: skip
    assert cli.main(args) == 0
    poses = load_npz(out)
    error_m = np.linalg.norm(poses.points3d - session.scene.points3d, axis=-1)
    assert np.isfinite(error_m).mean() > 0.9
    assert np.nanmedian(error_m) < 0.06  # measured 0.031 m (the model card: 1-2 cm at full size)
    assert np.all(np.nanmedian(error_m[:, 0], axis=1) < 0.15)  # every index, both chunks locked on


def test_a_mono_crop_is_the_runtime_crop_of_the_model() -> None:
    from acquisition.cameras.protocol import PixelFormat
    from inference.geometry import studio_rig
    from inference.model import CropBox, crop_frame
    from inference.offline.detect import ViewFrame, crop_view

    frame = np.random.default_rng(0).integers(0, 256, (512, 640), dtype=np.uint8)
    view = ViewFrame(studio_rig(2)[0], frame, PixelFormat.MONO8, 0)
    for box in (
        CropBox(-30, -20, 200),
        CropBox(100, 50, 64),
        CropBox(500, 400, 300),
        CropBox(10, 10, 128),
    ):
        np.testing.assert_array_equal(
            crop_view(view, box, 128), crop_frame(frame, PixelFormat.MONO8, box, 128)
        )


def test_the_calibration_the_session_recorded_is_used_unless_it_changed(
    recorded, tmp_path, capsys
) -> None:
    import hashlib
    import json
    import shutil

    session, model = recorded
    folder = tmp_path / "session"
    shutil.copytree(session.folder, folder)
    calibration = tmp_path / "calibration.toml"
    shutil.copy(session.calibration, calibration)
    digest = hashlib.sha256(calibration.read_bytes()).hexdigest()
    (folder / "session-manifest.json").write_text(
        json.dumps({"calibration": {"path": str(calibration), "sha256": digest}})
    )
    args = [
        "infer",
        str(folder),
        "--model",
        str(model),
        "-o",
        str(tmp_path / "p.npz"),
        "--chunk-size",
        str(CHUNK),
    ]
    assert cli.main(args) == 0
    assert load_npz(tmp_path / "p.npz").info["calibration_sha256"] == digest
    calibration.write_text(calibration.read_text() + "\n# recalibrated\n")
    args[args.index("-o") + 1] = str(tmp_path / "q.npz")
    assert cli.main(args) == 2
    assert (
        f"{folder}: the calibration {calibration} has changed since the session was recorded"
        in capsys.readouterr().err
    )
