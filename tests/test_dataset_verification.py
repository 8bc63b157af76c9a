import csv

import numpy as np
import pytest

from inference.dataset.annotations import Annotations
from inference.dataset.proposals import propose_views
from inference.dataset.verification import (
    apply_corrections,
    corrections_template,
    verify_annotations,
    write_report,
)
from inference.geometry import studio_rig, triangulate
from inference.geometry.skeleton import MACAQUE
from tests.dataset_helpers import simulated_annotations, small_studio


@pytest.fixture(scope="module")
def case():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    rng = np.random.default_rng(5)
    annotations, clean = simulated_annotations(scene, rig, np.arange(0, 60, 2), rng, sigma_px=2.5)
    labelled = np.isfinite(clean[..., 0])
    injected = labelled & (rng.random(labelled.shape) < 0.1)
    points = annotations.points.copy()
    points[injected] += np.array([25.0, -18.0])  # ~31 px
    return rig, Annotations(annotations.frames, annotations.cameras, points), labelled, injected


def test_injected_errors_are_flagged_and_clean_ones_are_not(case):
    rig, annotations, labelled, injected = case
    ver = verify_annotations(annotations, rig)
    tested = ver.verified | ver.outvoted  # by leave-one-out
    assert injected[tested].sum() > 20
    assert ver.outvoted[injected & tested].mean() >= 0.9
    assert ver.outvoted[labelled & ~injected & tested].mean() <= 0.03
    assert not ver.flagged[~labelled].any()
    # the other flags are two-view pairs that disagree: both sent for a look
    assert (ver.flagged == (ver.outvoted | ver.pair_disagrees)).all()
    assert set(ver.reason[ver.flagged & ~ver.outvoted]) == {"pair disagrees"}
    # the threshold is an angle: 12.5 mrad on the studio's 787 px lenses
    np.testing.assert_allclose(ver.threshold_px, 12.5 * 0.787)


def test_leave_one_out_sees_an_error_the_plain_fit_hides():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    truth = scene.points3d[0, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=3)
    points = np.stack([rig[n].project(truth) for n in names])
    points[0, 0] += [15.0, 0.0]
    ann = Annotations(np.zeros(3, int), tuple(names), points)
    ver = verify_annotations(ann, rig, threshold_mrad=1000.0)  # score only
    # left out, the others (exact) put it where it belongs: the full 15 px show
    np.testing.assert_allclose(
        np.linalg.norm(ver.reprojected[0, 0] - points[0, 0]), 15.0, atol=1e-3
    )
    # a plain fit over all three views hides much of it
    fit = triangulate(points[:, :1], rig, camera_names=names, mode="dlt")
    plain = np.linalg.norm(rig[names[0]].project(fit.points3d)[0] - points[0, 0])
    assert plain < 0.8 * ver.error_px[0, 0] < 0.8 * 15.0
    assert ver.error_px[1:, 1].max() < 1e-3


def test_report_and_corrections_are_honoured(case, tmp_path):
    rig, annotations, labelled, _ = case
    ver = verify_annotations(annotations, rig)
    rows = write_report(tmp_path / "report.csv", annotations, ver)
    with (tmp_path / "report.csv").open() as handle:
        table = list(csv.DictReader(handle))
    assert rows == len(table) == labelled.sum()
    assert sum(int(r["flagged"]) for r in table) == ver.flagged.sum()
    template = corrections_template(annotations, ver)
    entries = template["corrections"]
    assert len(entries) == (ver.flagged | ver.pair_disagrees).sum()
    dropped = [e for e in entries if e["action"] == "drop"]
    assert len(dropped) == ver.flagged.sum()
    assert {e["reason"] for e in entries} == {"leave-one-out", "pair disagrees"}
    assert sum(r["reason"] == "pair disagrees" for r in table) == ver.pair_disagrees.sum()
    # with pair flags off, a disagreeing pair is listed for a look but kept
    unflagged = corrections_template(annotations, verify_annotations(annotations, rig, flag_pairs=False))
    keep = [e for e in unflagged["corrections"] if e["action"] == "keep"]
    assert len(keep) == ver.pair_disagrees.sum()
    assert {e["reason"] for e in keep} == {"two views disagree"}
    kept = apply_corrections(annotations, ver.flagged, template, "c.json")
    assert np.isnan(kept.points[ver.flagged]).all()
    index = {
        (f, c): i
        for i, (f, c) in enumerate(zip(annotations.frames, annotations.cameras, strict=True))
    }
    moved, restored = dropped[0], dropped[1]
    moved.update(action="move", xy=[10.0, 20.0])
    restored["action"] = "keep"
    kept = apply_corrections(annotations, ver.flagged, template, "c.json")
    i, j = index[(moved["frame"], moved["camera"])], MACAQUE.index(moved["landmark"])
    np.testing.assert_array_equal(kept.points[i, j], [10.0, 20.0])
    i, j = index[(restored["frame"], restored["camera"])], MACAQUE.index(restored["landmark"])
    np.testing.assert_array_equal(kept.points[i, j], annotations.points[i, j])


def test_two_views_that_disagree_are_flagged_both_or_reported_only():
    scene, _, _ = small_studio()
    rig = studio_rig(62)
    truth = scene.points3d[0, 0]
    names = propose_views(truth.mean(axis=0), rig, n_views=2)
    points = np.stack([rig[n].project(truth) for n in names])
    # the epipolar direction in view 0 of landmark 0: the other view's ray, projected
    ray = truth[0] + np.linspace(-0.05, 0.05, 2)[:, None] * (truth[0] - rig[names[1]].center)
    along = np.diff(rig[names[0]].project(ray), axis=0)[0]
    along /= np.linalg.norm(along)
    across = np.array([-along[1], along[0]])
    shifted = points.copy()
    shifted[0, 0] += 20.0 * across
    shifted[0, 1] += 20.0 * along
    ann = Annotations(np.zeros(2, int), tuple(names), shifted)
    ver = verify_annotations(ann, rig, flag_pairs=False)
    assert not ver.flagged.any() and np.isnan(ver.error_px).all()
    assert ver.pair_error_px[0, 0] > 12.0 and ver.pair_disagrees[:, 0].all()
    both = verify_annotations(ann, rig)  # by default: both flagged, neither known to be wrong
    assert (both.flagged == both.pair_disagrees).all() and both.flagged[:, 0].all()
    assert list(both.reason[:, 0]) == ["pair disagrees"] * 2
    assert ver.pair_error_px[0, 1] < 1.0 and not ver.pair_disagrees[:, 1].any()
    assert ver.pair_error_px[0, 2] < 1e-3


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        (
            {"frame": 0, "camera": "nope", "landmark": "nose"},
            "^c.json: corrections\\[0\\]: no annotation of frame 0 in camera 'nope'$",
        ),
        (
            {"frame": 0, "camera": "C", "landmark": "elbow"},
            "^c.json: corrections\\[0\\]: unknown landmark 'elbow'$",
        ),
        (
            {"frame": 0, "camera": "C", "landmark": "nose", "action": "fix"},
            "^c.json: corrections\\[0\\]: action must be one of drop, keep, move, got 'fix'$",
        ),
        (
            {"frame": 0, "camera": "C", "landmark": "nose", "action": "move"},
            "^c.json: corrections\\[0\\]: action 'move' needs xy, two finite numbers$",
        ),
        ({"camera": "C"}, "^c.json: corrections\\[0\\]: needs frame, camera and landmark$"),
    ],
)
def test_bad_corrections_are_refused(case, entry, message):
    _, annotations, _, _ = case
    entry = {**entry, "camera": annotations.cameras[0]} if entry.get("camera") == "C" else entry
    doc = {"format": "oms-annotation-corrections", "version": 1, "corrections": [entry]}
    with pytest.raises(ValueError, match=message):
        apply_corrections(
            Annotations(annotations.frames * 0, annotations.cameras, annotations.points),
            None,
            doc,
            "c.json",
        )


def test_bad_inputs_are_refused(case):
    rig, annotations, _, _ = case
    with pytest.raises(ValueError, match=r"^threshold_mrad must be > 0, got 0$"):
        verify_annotations(annotations, rig, threshold_mrad=0)
    other = Annotations(annotations.frames[:1], ("cam_x",), annotations.points[:1])
    with pytest.raises(
        ValueError, match=r"^annotations name camera 'cam_x', which the rig does not have$"
    ):
        verify_annotations(other, rig)
