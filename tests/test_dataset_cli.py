"""``oms dataset``: the whole pipeline on rendered frames, through the command line."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from global_server.cli import main
from inference.dataset.frames import write_frame
from inference.geometry.skeleton import MACAQUE
from inference.model.training_set import load_training_set
from tests.dataset_helpers import small_studio

N_FRAMES = 30


@pytest.fixture(scope="module")
def studio_files(tmp_path_factory):
    scene, rig, frames = small_studio()
    root = tmp_path_factory.mktemp("studio")
    for camera in rig.names:
        for f in range(N_FRAMES):
            write_frame(root / "frames" / camera / f"{f:06d}.png", frames.frame(camera, f))
        write_frame(root / "background" / camera / "000000.png", frames.background(camera))
    rig.save(root / "calib.toml")
    return scene, rig, root


def _oms(*args) -> int:
    return main(["dataset", *map(str, args)])


def _coco_from_truth(task_dir, scene, rig, rng):
    """What annotators would return: visible landmarks inside each crop, 2 px noise."""
    task = json.loads((task_dir / "task.json").read_text())
    images, annotations = [], []
    for image in task["images"]:
        crop, size = image["crop"], image["size"]
        uv = rig[image["camera"]].project(scene.points3d[image["frame"], 0])
        xy = (uv + 0.5 - [crop["x0"], crop["y0"]]) * size / crop["side"] - 0.5
        xy += rng.normal(0, 1.0, xy.shape)
        inside = np.all((xy >= 0) & (xy < size - 1), axis=1)
        keypoints = [
            v for p, ok in zip(xy, inside, strict=True) for v in (*(p if ok else (0, 0)), 2 * ok)
        ]
        images.append({"id": image["id"], "file_name": image["file"]})
        annotations.append({"image_id": image["id"], "keypoints": [float(v) for v in keypoints]})
    return {"images": images, "annotations": annotations,
            "categories": [{"name": "macaque", "keypoints": list(MACAQUE.landmarks)}]}  # fmt: skip


def _misplace_one(task_dir, doc):
    """Move one landmark 25 crop pixels in an image whose frame has it in >= 3 others."""
    task = json.loads((task_dir / "task.json").read_text())["images"]
    labelled = np.array([a["keypoints"][2::3] for a in doc["annotations"]]) > 0
    frames = np.array([im["frame"] for im in task])
    for i, image in enumerate(task):
        same = frames == image["frame"]
        for j in np.flatnonzero(labelled[i] & (labelled[same].sum(axis=0) >= 4)):
            x = doc["annotations"][i]["keypoints"][3 * j]
            if x + 25 < image["size"] - 1:
                doc["annotations"][i]["keypoints"][3 * j] = x + 25
                return image["frame"], image["camera"], MACAQUE.landmarks[j]
    raise AssertionError("no landmark seen in four views")


def test_pipeline_end_to_end(studio_files, tmp_path, capsys):
    scene, rig, root = studio_files
    calib, frames = root / "calib.toml", root / "frames"
    keyframes = tmp_path / "keyframes.json"
    assert _oms("keyframes", "--frames", frames, "--calibration", calib, "--background",
                root / "background", "--count", 4, "--out", keyframes) == 0  # fmt: skip
    doc = json.loads(keyframes.read_text())
    assert len(doc["frames"]) == 4 and doc["sequence_frames"] == N_FRAMES
    truth = scene.points3d[doc["frames"], 0].mean(axis=1)
    assert np.linalg.norm(np.array(doc["centres"]) - truth, axis=1).max() < 0.3

    by_ratio = tmp_path / "by_ratio.json"
    assert _oms("keyframes", "--frames", frames, "--calibration", calib, "--ratio", 0.1,
                "--out", by_ratio) == 0  # fmt: skip
    assert len(json.loads(by_ratio.read_text())["frames"]) == 3

    task = tmp_path / "task"
    assert _oms("propose", "--keyframes", keyframes, "--frames", frames, "--calibration", calib,
                "--views", 4, "--out", task) == 0  # fmt: skip
    coco = tmp_path / "coco.json"
    doc = _coco_from_truth(task, scene, rig, np.random.default_rng(0))
    wrong = _misplace_one(task, doc)
    coco.write_text(json.dumps(doc))
    annotations = tmp_path / "annotations.json"
    assert _oms("import", "--task", task, "--coco", coco, "--out", annotations) == 0

    checked = tmp_path / "verify"
    assert _oms("verify", "--annotations", annotations, "--calibration", calib, "--task", task,
                "--out", checked) == 0  # fmt: skip
    with (checked / "verification.csv").open() as handle:
        flagged = {
            (int(r["frame"]), r["camera"], r["landmark"])
            for r in csv.DictReader(handle)
            if r["flagged"] == "1"
        }
    assert wrong in flagged
    assert (checked / "overlays" / f"{wrong[0]:06d}_{wrong[1]}.png").is_file()
    corrections = json.loads((checked / "corrections.json").read_text())["corrections"]
    dropped = {
        (c["frame"], c["camera"], c["landmark"]) for c in corrections if c["action"] == "drop"
    }
    assert dropped == flagged
    summary = json.loads((checked / "summary.json").read_text())
    assert summary["flag_pairs"] and summary["skeleton_prior"] and summary["bone_sigmas"] == 4.0
    assert sum(summary["flagged_by_reason"].values()) == len(flagged)
    # pair flags and the skeleton prior off: only leave-one-out flags
    plain = tmp_path / "verify-plain"
    assert _oms("verify", "--annotations", annotations, "--calibration", calib, "--out", plain,
                "--no-pair-flags", "--no-skeleton-prior") == 0  # fmt: skip
    with (plain / "verification.csv").open() as handle:
        reasons = {r["reason"] for r in csv.DictReader(handle) if r["flagged"] == "1"}
    assert reasons <= {"leave-one-out"}
    assert "bones" not in json.loads((plain / "summary.json").read_text())
    labels = tmp_path / "labels.npz"
    assert _oms("propagate", "--annotations", annotations, "--calibration", calib,
                "--verification", checked, "--out", labels) == 0  # fmt: skip
    amplification = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert amplification["image_amplification"] > 1.5  # 4 annotated views of 8

    out = tmp_path / "set"
    assert (
        _oms("export", "--labels", labels, "--frames", frames, "--crop-size", 32, "--out", out) == 0
    )
    manifest, batch = load_training_set(out)
    assert manifest["crop_size"] == 32 and len(batch.images) % 10 == 0 and batch.visible.any()

    # the model's training reads it: one step of `oms model train --data`
    model = tmp_path / "m.onnx"
    assert (
        main(["model", "train", "--data", str(out), "--out", str(model), "--steps", "1", "--quiet"])
        == 0
    )
    assert (
        model.is_file()
        and json.loads((tmp_path / "m.onnx.training.json").read_text())["steps"] == 1
    )


def test_operator_errors_exit_2(studio_files, tmp_path, capsys):
    _, _, root = studio_files
    calib, frames = root / "calib.toml", root / "frames"
    assert (
        _oms("keyframes", "--frames", frames, "--calibration", calib, "--out", tmp_path / "k.json")
        == 2
    )
    assert "give one of --count and --ratio" in capsys.readouterr().err
    assert _oms("keyframes", "--frames", tmp_path / "none", "--calibration", calib, "--count", 2,
                "--out", tmp_path / "k.json") == 2  # fmt: skip
    assert f"frames folder {tmp_path / 'none'} does not exist" in capsys.readouterr().err
    assert _oms("keyframes", "--frames", frames, "--calibration", calib, "--count", 99,
                "--out", tmp_path / "k.json") == 2  # fmt: skip
    assert "asked for 99 keyframes of a 30-frame sequence" in capsys.readouterr().err
    (tmp_path / "task").mkdir()
    (tmp_path / "coco.json").write_text("{}")
    assert _oms("import", "--task", tmp_path / "task", "--coco", tmp_path / "coco.json",
                "--out", tmp_path / "a.json") == 2  # fmt: skip
    assert "no annotation task" in capsys.readouterr().err
    assert _oms("propagate", "--annotations", tmp_path / "a.json", "--calibration", calib,
                "--verification", tmp_path, "--out", tmp_path / "l.npz") == 2  # fmt: skip
    assert "no flags.npy" in capsys.readouterr().err
    assert _oms("export", "--labels", tmp_path / "l.npz", "--frames", frames, "--crop-size", "x",
                "--out", tmp_path / "s") == 2  # fmt: skip
    assert "--crop-size must be a number, got 'x'" in capsys.readouterr().err
    for bad, message in ((["--bone-sigmas", "0"], "--bone-sigmas must be a number > 0, got '0'"),
                         (["--bone-sigmas", "3", "--no-skeleton-prior"],
                          "--bone-sigmas has no effect with --no-skeleton-prior")):  # fmt: skip
        assert _oms("verify", "--annotations", tmp_path / "a.json", "--calibration", calib,
                    "--out", tmp_path / "v", *bad) == 2  # fmt: skip
        assert message in capsys.readouterr().err


def test_follow_up_round_makes_two_view_landmarks_verifiable(studio_files, tmp_path, capsys):
    scene, rig, root = studio_files
    calib, frames = root / "calib.toml", root / "frames"
    keys = [0, 10, 20]
    keyframes = tmp_path / "keyframes.json"
    keyframes.write_text(json.dumps({
        "format": "oms-keyframes", "version": 1, "frames": keys,
        "centres": scene.points3d[keys, 0].mean(axis=1).tolist(), "speed_m_s": [0.0] * 3,
        "seen": [[True] * len(rig)] * 3, "cameras": rig.names, "sequence_frames": N_FRAMES,
    }))  # fmt: skip
    task = tmp_path / "task"
    assert _oms("propose", "--keyframes", keyframes, "--frames", frames, "--calibration", calib,
                "--views", 2, "--out", task) == 0  # fmt: skip
    rng = np.random.default_rng(1)
    (tmp_path / "coco.json").write_text(json.dumps(_coco_from_truth(task, scene, rig, rng)))
    first = tmp_path / "annotations.json"
    assert _oms("import", "--task", task, "--coco", tmp_path / "coco.json", "--out", first) == 0
    check = tmp_path / "check"
    assert _oms("verify", "--annotations", first, "--calibration", calib, "--out", check) == 0
    before = json.loads((check / "summary.json").read_text())
    assert before["verified"] == before["flagged"] == 0  # two views: nothing can be tested
    assert before["unverifiable"] == before["annotations"] > 0
    with (check / "verification.csv").open() as handle:
        assert {r["status"] for r in csv.DictReader(handle)} == {"unverifiable"}

    more = tmp_path / "follow-up"
    assert _oms("follow-up", "--annotations", first, "--calibration", calib, "--frames", frames,
                "--out", more) == 0  # fmt: skip
    asked = json.loads((more / "task.json").read_text())
    assert asked["round"] == 2 and asked["images"]
    assert all(image["landmarks"] for image in asked["images"])
    taken = {
        (im["frame"], im["camera"]) for im in json.loads((task / "task.json").read_text())["images"]
    }
    assert not taken & {(im["frame"], im["camera"]) for im in asked["images"]}
    (tmp_path / "coco2.json").write_text(json.dumps(_coco_from_truth(more, scene, rig, rng)))
    second = tmp_path / "annotations2.json"
    assert _oms("import", "--task", more, "--coco", tmp_path / "coco2.json", "--out", second) == 0
    check2 = tmp_path / "check2"
    assert _oms("verify", "--annotations", first, second, "--calibration", calib,
                "--out", check2) == 0  # fmt: skip
    after = json.loads((check2 / "summary.json").read_text())
    assert after["verified"] > 0.8 * before["annotations"]
    assert after["unverifiable"] < 0.1 * after["annotations"]
    labels = tmp_path / "labels.npz"
    assert _oms("propagate", "--annotations", first, second, "--calibration", calib,
                "--verification", check2, "--out", labels) == 0  # fmt: skip
    strict = tmp_path / "strict.npz"
    assert _oms("propagate", "--annotations", first, second, "--calibration", calib,
                "--verification", check2, "--verified-only", "--out", strict) == 0  # fmt: skip
    kept_all = np.load(labels)["annotated"].sum()
    kept_verified = np.load(strict)["annotated"].sum()
    assert kept_verified == after["verified"]
    assert kept_all == after["verified"] + after["unverifiable"]
    # a second follow-up into the same folder is refused; a file given twice is an error
    capsys.readouterr()
    assert _oms("follow-up", "--annotations", first, "--calibration", calib, "--frames", frames,
                "--out", more) == 2  # fmt: skip
    assert f"{more} holds an annotation task already" in capsys.readouterr().err
    assert _oms("verify", "--annotations", first, first, "--calibration", calib,
                "--out", check2) == 2  # fmt: skip
    assert "is annotated in" in capsys.readouterr().err
