import json

import numpy as np
import pytest

from inference.dataset.annotations import Annotations, merge_annotations
from inference.dataset.followup import propose_followup
from inference.dataset.proposals import load_task, propose_views
from inference.dataset.verification import summary, verify_annotations
from inference.geometry import studio_rig
from inference.geometry.skeleton import MACAQUE
from tests.dataset_helpers import small_studio


def _exact(truth, rig, names, frame=0):
    points = np.stack([rig[n].project(truth) for n in names])
    return Annotations(np.full(len(names), frame), tuple(names), points)


def test_an_outlier_of_three_leaves_the_other_two_unverifiable():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    truth = scene.points3d[0, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=3)
    ann = _exact(truth, rig, names)
    ann.points[0, 0] += [30.0, 0.0]
    ver = verify_annotations(ann, rig)
    assert ver.status[0, 0] == "flagged"
    assert list(ver.status[1:, 0]) == ["unverifiable"] * 2  # two left cannot test each other
    assert (ver.status[:, 1:] == "verified").all()
    assert (ver.views == 3).all()
    counts = summary(ver)
    assert counts["flagged"] == 1 and counts["unverifiable"] == 2
    assert counts["by_views"]["3"]["verified"] == 3 * 12
    # the follow-up asks for the short landmark only, in a camera not yet annotated
    requests = propose_followup(ann, ver, rig, spare=0)
    assert requests and all(r.landmarks == ("nose",) for r in requests)
    assert not {r.camera for r in requests} & set(names)
    assert len(requests) == 1  # one view short, no spare
    assert len(propose_followup(ann, ver, rig)) == 2  # by default one spare view


def test_answered_follow_ups_verify_the_short_landmarks():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    rng = np.random.default_rng(2)
    parts = []
    for f in range(0, 60, 6):  # two views per frame: nothing testable
        truth = scene.points3d[f, 0]
        ann = _exact(truth, rig, propose_views(truth.mean(axis=0), rig, n_views=2), frame=f)
        parts.append(
            Annotations(ann.frames, ann.cameras, ann.points + rng.normal(0, 2, ann.points.shape))
        )
    first = merge_annotations([(p, f"part {i}") for i, p in enumerate(parts)])
    ver = verify_annotations(first, rig)
    assert ver.unverifiable.all()
    requests = propose_followup(first, ver, rig, spare=0)
    frames, cams, points = [], [], []
    for r in requests:  # exact answers of what was asked
        truth = rig[r.camera].project(scene.points3d[r.frame, 0])
        asked = np.isin(MACAQUE.landmarks, r.landmarks)[:, None]
        frames.append(r.frame)
        cams.append(r.camera)
        points.append(np.where(asked, truth, np.nan))
        assert np.all(r.crop.to_crop(truth[asked[:, 0]], r.crop.side) >= 0)
    more = Annotations(np.array(frames), tuple(cams), np.array(points))
    both = merge_annotations([(first, "a.json"), (more, "b.json")])
    after = verify_annotations(both, rig)
    assert after.verified[: len(first.frames)].mean() > 0.9
    assert not after.flagged.any()


def test_bad_inputs_are_refused():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    truth = scene.points3d[0, 0]
    ann = _exact(truth, rig, propose_views(truth.mean(axis=0), rig, n_views=3))
    ver = verify_annotations(ann, rig)
    with pytest.raises(ValueError, match=r"^min_views must be within 2\.\.62, got 1$"):
        propose_followup(ann, ver, rig, min_views=1)
    with pytest.raises(ValueError, match=r"^spare must be >= 0, got -1$"):
        propose_followup(ann, ver, rig, spare=-1)
    with pytest.raises(ValueError, match=r"^max_images_per_frame must be >= 1, got 0$"):
        propose_followup(ann, ver, rig, max_images_per_frame=0)
    other = Annotations(ann.frames[:2], ann.cameras[:2], ann.points[:2])
    with pytest.raises(ValueError, match=r"^the verification is of other annotations"):
        propose_followup(other, ver, rig)
    with pytest.raises(ValueError, match=r"^no annotations to merge$"):
        merge_annotations([])
    with pytest.raises(
        ValueError,
        match=rf"^b\.json: frame 0 of camera '{ann.cameras[1]}' is annotated in a\.json too$",
    ):
        merge_annotations(
            [
                (ann, "a.json"),
                (Annotations(ann.frames[1:2], ann.cameras[1:2], ann.points[1:2]), "b.json"),
            ]
        )


def test_a_task_asking_for_an_unknown_landmark_is_refused(tmp_path):
    image = {"id": 0, "file": "images/a.png", "frame": 0, "camera": "c",
             "crop": {"x0": 0, "y0": 0, "side": 10}, "size": 10, "landmarks": ["nose", "elbow"]}  # fmt: skip
    doc = {"format": "oms-annotation-task", "version": 1, "images": [image]}
    (tmp_path / "task.json").write_text(json.dumps(doc))
    with pytest.raises(
        ValueError, match=r"task\.json: images\[0\] asks for unknown landmark 'elbow'$"
    ):
        load_task(tmp_path)
    image["landmarks"] = ["nose"]
    (tmp_path / "task.json").write_text(json.dumps(doc))
    assert load_task(tmp_path)[0].landmarks == ("nose",)


def test_a_landmark_an_image_did_not_ask_for_is_not_taken_as_hidden():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    truth = scene.points3d[0, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=3)
    tail = MACAQUE.index("tail")
    first = _exact(truth, rig, names)
    first.points[1:, tail] = np.nan  # seen by the first view only; the others found it hidden
    ver = verify_annotations(first, rig)
    wanted = [r.camera for r in propose_followup(first, ver, rig) if "tail" in r.landmarks]
    assert wanted
    # a follow-up image beside a wanted camera, that asked for the nose only
    target = rig[wanted[0]]
    beside = min((c for c in rig if c.name not in {*names, *wanted}),
                 key=lambda c: np.linalg.norm(c.center - target.center))  # fmt: skip
    nose_only = np.where(np.arange(MACAQUE.n_landmarks)[:, None] == 0, beside.project(truth), np.nan)
    asked = np.zeros((1, MACAQUE.n_landmarks), bool)
    asked[0, 0] = True
    more = Annotations(np.zeros(1, int), (beside.name,), nose_only[None], asked)
    both = merge_annotations([(first, "a.json"), (more, "b.json")])
    ver = verify_annotations(both, rig)
    again = [r.camera for r in propose_followup(both, ver, rig) if "tail" in r.landmarks]
    assert wanted[0] in again
    # blind to what it asked for, the same image would count as one that found the tail hidden
    blind = [r.camera for r in propose_followup(both, ver, rig, asked=np.ones((4, 13), bool))
             if "tail" in r.landmarks]  # fmt: skip
    assert wanted[0] not in blind
    with pytest.raises(ValueError, match=r"^asked must be \(images, landmarks\) \(4, 13\), got \(3, 13\)$"):
        propose_followup(both, ver, rig, asked=np.ones((3, 13), bool))
