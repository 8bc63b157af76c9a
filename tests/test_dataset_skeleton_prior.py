"""The skeleton prior of verification (bones measured on verified landmarks) and pair flags."""

import numpy as np
import pytest

from inference.dataset.annotations import Annotations
from inference.dataset.proposals import propose_views
from inference.dataset.skeleton_prior import estimate_bone_lengths, ray_consistent
from inference.dataset.verification import verify_annotations
from inference.geometry import studio_rig
from inference.geometry.skeleton import COCO, MACAQUE
from tests.dataset_helpers import small_studio

HAND, SHOULDER = MACAQUE.index("left_hand"), MACAQUE.index("left_shoulder")


@pytest.fixture(scope="module")
def session():
    """20 frames of one animal, every landmark in 4 views with 1 px noise: bones measurable."""
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    rng = np.random.default_rng(11)
    frames, cams, points = [], [], []
    for f in range(0, 60, 3):
        truth = scene.points3d[f, 0]
        for name in propose_views(truth.mean(axis=0), rig, n_views=4):
            frames.append(f)
            cams.append(name)
            points.append(rig[name].project(truth) + rng.normal(0, 1.0, (MACAQUE.n_landmarks, 2)))
    return scene, rig, Annotations(np.array(frames), tuple(cams), np.array(points))


def _with_frame(annotations, frame, cams, points):
    return Annotations(
        np.concatenate([annotations.frames, np.full(len(cams), frame)]),
        annotations.cameras + tuple(cams),
        np.concatenate([annotations.points, points]),
    )


def _one_view_hand(scene, rig, shift_px):
    """Frame 1 (not among the session's), 4 views, the left hand in only the view where
    its bone is most across the line of sight, moved ``shift_px`` away from the shoulder."""
    truth = scene.points3d[1, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=4)
    bone = truth[HAND] - truth[SHOULDER]
    sight = [truth[HAND] - rig[n].center for n in names]
    across = [np.linalg.norm(np.cross(bone, s)) / np.linalg.norm(s) for s in sight]
    best = int(np.argmax(across))
    points = np.stack([rig[n].project(truth) for n in names])
    points[:, HAND] = np.nan
    hand, shoulder = rig[names[best]].project(truth)[HAND], points[best, SHOULDER]
    points[best, HAND] = hand + shift_px * (hand - shoulder) / np.linalg.norm(hand - shoulder)
    return names, points, best


def test_bone_lengths_are_the_animals(session):
    scene, rig, annotations = session
    ver = verify_annotations(annotations, rig)
    assert ver.verified.all()
    truth = scene.points3d[0, 0]
    for e, (a, b) in enumerate(MACAQUE.edges):
        assert ver.bones.samples[e] == 20
        assert ver.bones.length_m[e] == pytest.approx(np.linalg.norm(truth[a] - truth[b]), abs=0.01)
        assert 0 < ver.bones.scale_m[e] < 0.01


def test_the_skeleton_catches_a_one_view_error(session):
    scene, rig, annotations = session
    for shift, expected in ((40.0, "skeleton"), (0.0, "")):
        names, points, best = _one_view_hand(scene, rig, shift)
        ann = _with_frame(annotations, 1, names, points)
        ver = verify_annotations(ann, rig)
        row = len(annotations.frames) + best
        assert ver.views[row, HAND] == 1
        assert ver.reason[row, HAND] == expected
        assert ver.status[row, HAND] == ("flagged" if expected else "unverifiable")
        # without the prior a 1-view annotation cannot be tested at all
        off = verify_annotations(ann, rig, skeleton=None)
        assert off.status[row, HAND] == "unverifiable" and off.bones is None


def test_a_disagreeing_pair_is_flagged_both_unless_switched_off(session):
    scene, rig, annotations = session
    truth = scene.points3d[1, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=4)
    points = np.stack([rig[n].project(truth) for n in names])
    points[2:, HAND] = np.nan  # the hand in two views: untestable by leave-one-out
    points[0, HAND] += [30.0, -30.0]
    ann = _with_frame(annotations, 1, names, points)
    rows = len(annotations.frames) + np.arange(2)
    ver = verify_annotations(ann, rig, skeleton=None)
    assert ver.pair_disagrees[rows, HAND].all()
    assert list(ver.reason[rows, HAND]) == ["pair disagrees"] * 2
    assert ver.flagged[rows, HAND].all()
    kept = verify_annotations(ann, rig, skeleton=None, flag_pairs=False)
    assert ver.pair_disagrees[rows, HAND].all() and not kept.flagged[rows, HAND].any()
    assert list(kept.status[rows, HAND]) == ["unverifiable"] * 2
    # where the skeleton tells the culprit apart only it is flagged, the other stays unverifiable
    names, points, best = _one_view_hand(scene, rig, 40.0)
    other = (best + 1) % 4
    points[other, HAND] = rig[names[other]].project(truth)[HAND]
    ver = verify_annotations(_with_frame(annotations, 1, names, points), rig)
    rows = len(annotations.frames) + np.array([best, other])
    assert list(ver.reason[rows, HAND]) == ["skeleton", ""]
    assert list(ver.status[rows, HAND]) == ["flagged", "unverifiable"]


def test_bones_in_the_fit_catch_an_error_a_narrow_baseline_hides(session):
    """Three views, two of them 8-15 degrees apart looking along the forearm: their fit
    knows little of the hand's depth, so the third view's error along where that depth
    projects passes leave-one-out alone; the bone to the shoulder knows the depth."""
    scene, rig, annotations = session
    truth = scene.points3d[1, 0]
    hand = truth[HAND]
    forearm = (hand - truth[SHOULDER]) / np.linalg.norm(hand - truth[SHOULDER])

    def sees(camera):
        uv = camera.project(hand[None])[0]
        inside = 0 <= uv[0] < camera.size[0] and 0 <= uv[1] < camera.size[1]
        return camera.world_to_camera(hand[None])[0, 2] > 0 and inside

    sight = {c.name: (c.center - hand) / np.linalg.norm(c.center - hand) for c in rig if sees(c)}
    pairs = [(a, b) for a in sight for b in sight
             if a < b and 8 <= np.degrees(np.arccos(sight[a] @ sight[b])) <= 15]  # fmt: skip
    a, b = max(pairs, key=lambda ab: abs((sight[ab[0]] + sight[ab[1]]) @ forearm))
    depth = (sight[a] + sight[b]) / np.linalg.norm(sight[a] + sight[b])
    c = min(sight, key=lambda n: abs(sight[n] @ depth))  # the third view: across that depth
    points = np.stack([rig[n].project(truth) for n in (a, b, c)])
    along = rig[c].project(np.stack([hand - 0.05 * depth, hand + 0.05 * depth]))
    points[2, HAND] += 25.0 * (along[1] - along[0]) / np.linalg.norm(along[1] - along[0])
    ann = _with_frame(annotations, 1, [a, b, c], points)
    row = len(annotations.frames) + 2
    alone = verify_annotations(ann, rig, bones_in_loo=False)
    assert alone.status[row, HAND] == "verified" and alone.error_px[row, HAND] < 5.0
    ver = verify_annotations(ann, rig)
    assert ver.reason[row, HAND] == "leave-one-out"
    assert ver.error_px[row, HAND] > ver.threshold_px[row, HAND]


def test_ray_test_without_neighbours_passes_and_takes_one_or_two_views():
    rig = studio_rig(62)
    view = (rig.names[0], np.array([100.0, 100.0]), 10.0)
    assert ray_consistent(rig, [view], np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match=r"^a ray test takes one or two annotations, got 3$"):
        ray_consistent(rig, [view] * 3, np.zeros((1, 3)), np.ones(1), np.ones(1))


def test_bad_inputs_are_refused(session):
    _, rig, annotations = session
    with pytest.raises(ValueError, match=r"^bone_sigmas must be a finite number > 0, got 0$"):
        verify_annotations(annotations, rig, bone_sigmas=0)
    with pytest.raises(ValueError, match=r"^bone_sigmas must be a finite number > 0, got nan$"):
        verify_annotations(annotations, rig, bone_sigmas=float("nan"))
    with pytest.raises(
        ValueError,
        match=r"^skeleton 'coco' has landmarks nose, left_eye, .*; the annotations have nose, head, .*tail$",
    ):
        verify_annotations(annotations, rig, skeleton=COCO)
    with pytest.raises(ValueError, match=r"^points3d must be \(frames, 13, 3\), got \(4, 12, 3\)$"):
        estimate_bone_lengths(np.zeros((4, 12, 3)), MACAQUE)
    with pytest.raises(ValueError, match=r"^min_samples must be >= 2, got 1$"):
        estimate_bone_lengths(np.zeros((4, 13, 3)), MACAQUE, min_samples=1)
