import csv
import json

import numpy as np
import pytest

from inference.dataset.annotations import Annotations, import_coco, import_dlc
from inference.dataset.proposals import load_task, propose_views, write_annotation_task
from inference.geometry.skeleton import MACAQUE
from tests.dataset_helpers import small_studio

KEYS = np.array([5, 25])


@pytest.fixture(scope="module")
def task_dir(tmp_path_factory):
    scene, rig, frames = small_studio()
    directory = tmp_path_factory.mktemp("task")
    centres = scene.points3d[KEYS, 0].mean(axis=1)
    write_annotation_task(directory, KEYS, centres, rig, frames, n_views=3, crop_size=96)
    return directory


def _truth_in_crops(task):
    """Ground-truth landmarks of every task image, in its crop's pixels."""
    scene, rig, _ = small_studio()
    return [
        image.crop.to_crop(rig[image.camera].project(scene.points3d[image.frame, 0]), image.size)
        for image in task
    ]


def test_proposals_spread_views_that_see_the_centre():
    scene, rig, _ = small_studio()
    centre = scene.points3d[10, 0].mean(axis=0)
    names = propose_views(centre, rig, n_views=4)
    assert len(names) == 4 == len(set(names))
    for name in names:
        u, v = rig[name].project(centre[None])[0]
        assert 0 <= u < rig[name].size[0] and 0 <= v < rig[name].size[1]
    directions = rig.centers[rig.indices_of(names)] - centre
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    angles = np.degrees(np.arccos(np.clip(directions @ directions.T, -1, 1)))
    assert angles[np.triu_indices(4, 1)].min() > 20
    assert propose_views(centre, rig, n_views=4, seen=np.zeros(8, bool)) == []
    with pytest.raises(ValueError, match=r"^n_views must be within 2\.\.8, got 9$"):
        propose_views(centre, rig, n_views=9)


def test_task_records_crops_that_contain_the_animal(task_dir):
    task = load_task(task_dir)
    assert len(task) == 6 and {im.frame for im in task} == set(KEYS.tolist())
    for image, crop_points in zip(task, _truth_in_crops(task), strict=True):
        assert (task_dir / image.file).is_file() and image.size == 96
        inside = np.all((crop_points >= 0) & (crop_points < 96), axis=1)
        assert inside.mean() > 0.8


def _coco(task, points):
    return {
        "images": [{"id": 100 + im.id, "file_name": im.file} for im in task],
        "annotations": [
            {"image_id": 100 + im.id, "keypoints": [v for p in pts for v in (*p, 2)]}
            for im, pts in zip(task, points, strict=True)
        ],
        "categories": [{"name": "macaque", "keypoints": list(MACAQUE.landmarks)}],
    }


def _inside(points, size):
    return np.clip(points, 0, size - 1)


def test_coco_round_trip_to_full_frame(task_dir, tmp_path):
    task = load_task(task_dir)
    points = [_inside(p, 96) for p in _truth_in_crops(task)]
    points[0][3] = np.nan  # unlabelled: visibility flag 0 below
    doc = _coco(task, [np.nan_to_num(p) for p in points])
    doc["annotations"][0]["keypoints"][3 * 3 + 2] = 0
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(doc))
    annotations = import_coco(path, task)
    assert np.isnan(annotations.points[0, 3]).all()
    for i, image in enumerate(task):
        expected = image.crop.to_frame(points[i], 96)
        ok = np.isfinite(expected[:, 0])
        np.testing.assert_allclose(annotations.points[i][ok], expected[ok], atol=1e-9)
        assert annotations.cameras[i] == image.camera and annotations.frames[i] == image.frame
    saved = tmp_path / "annotations.json"
    annotations.save(saved)
    again = Annotations.load(saved)
    np.testing.assert_array_equal(again.points, annotations.points)


def test_dlc_round_trip(task_dir, tmp_path):
    task = load_task(task_dir)
    points = [_inside(p, 96) for p in _truth_in_crops(task)]
    path = tmp_path / "CollectedData_lab.csv"
    with path.open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(["scorer"] + ["lab"] * 26)
        out.writerow(["bodyparts"] + [n for n in MACAQUE.landmarks for _ in "xy"])
        out.writerow(["coords"] + ["x", "y"] * 13)
        for image, pts in zip(task, points, strict=True):
            cells = [f"{v:.3f}" for v in pts.ravel()]
            cells[0:2] = ["", ""]  # nose unlabelled
            out.writerow([f"labeled-data/task/{image.file.split('/')[-1]}", *cells])
    annotations = import_dlc(path, task)
    assert np.isnan(annotations.points[:, 0]).all()
    expected = task[1].crop.to_frame(points[1], 96)
    np.testing.assert_allclose(annotations.points[1, 1:], expected[1:], atol=2e-3)


def test_coco_errors_name_the_file_and_row(task_dir, tmp_path):
    task = load_task(task_dir)
    points = [_inside(p, 96) for p in _truth_in_crops(task)]
    path = tmp_path / "bad.json"

    doc = _coco(task, points)
    doc["categories"][0]["keypoints"][0] = "snout"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=f"^{path}: categories\\[0\\]: unknown landmark 'snout'"):
        import_coco(path, task)

    doc = _coco(task, points)
    doc["annotations"][2]["keypoints"][0] = 500.0
    path.write_text(json.dumps(doc))
    with pytest.raises(
        ValueError,
        match=f"^{path}: annotations\\[2\\]: nose at \\(500, .*\\) is outside the 96 x 96 crop",
    ):
        import_coco(path, task)

    doc = _coco(task, points)
    doc["annotations"][1]["image_id"] = 7
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=f"^{path}: annotations\\[1\\]: image_id 7 is not among"):
        import_coco(path, task)

    doc = _coco(task, points)
    doc["images"][0]["file_name"] = "other.png"
    path.write_text(json.dumps(doc))
    with pytest.raises(
        ValueError, match=f"^{path}: images\\[0\\]: file 'other.png' is not an image of the task$"
    ):
        import_coco(path, task)


def test_dlc_errors_name_the_file_and_line(task_dir, tmp_path):
    task = load_task(task_dir)
    path = tmp_path / "bad.csv"
    path.write_text("scorer,lab,lab\nbodyparts,elbow,elbow\ncoords,x,y\na.png,1,2\n")
    with pytest.raises(ValueError, match=f"^{path}: line 2, column 2: unknown landmark 'elbow'"):
        import_dlc(path, task)
    path.write_text("scorer,lab,lab\nbodyparts,nose,nose\ncoords,x,y\nmissing.png,1,2\n")
    with pytest.raises(
        ValueError, match=f"^{path}: line 4: image 'missing.png' is not an image of the task$"
    ):
        import_dlc(path, task)
    name = task[0].file.split("/")[-1]
    path.write_text(f"scorer,lab,lab\nbodyparts,nose,nose\ncoords,x,y\n{name},-3,2\n")
    with pytest.raises(
        ValueError, match=f"^{path}: line 4: nose at \\(-3, 2\\) is outside the 96 x 96 crop"
    ):
        import_dlc(path, task)


def test_a_follow_up_crop_records_the_landmarks_it_asked_for(task_dir, tmp_path):
    import dataclasses

    from inference.dataset.annotations import merge_annotations

    task = [dataclasses.replace(im, landmarks=("nose", "tail")) if im.id == 0 else im
            for im in load_task(task_dir)]  # fmt: skip
    points = [_inside(p, 96) for p in _truth_in_crops(task)]
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(_coco(task, points)))
    annotations = import_coco(path, task)
    expected = np.ones((len(task), MACAQUE.n_landmarks), bool)
    expected[0] = np.isin(MACAQUE.landmarks, ("nose", "tail"))
    np.testing.assert_array_equal(annotations.asked_mask, expected)
    saved = tmp_path / "annotations.json"
    annotations.save(saved)
    np.testing.assert_array_equal(Annotations.load(saved).asked, expected)
    first = Annotations(annotations.frames + 1, annotations.cameras, annotations.points)
    assert first.asked is None and first.asked_mask.all()
    merged = merge_annotations([(first, "a.json"), (annotations, "b.json")])
    np.testing.assert_array_equal(merged.asked, np.concatenate([expected * 0 + 1, expected]))
    with pytest.raises(ValueError, match=r"^asked must be \(images, landmarks\) \(6, 13\), got \(6, 12\)$"):
        Annotations(annotations.frames, annotations.cameras, annotations.points, np.ones((6, 12), bool))
    doc = json.loads(saved.read_text())
    doc["annotations"][0]["asked"] = ["nose", "elbow"]
    saved.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"annotations\[0\] is malformed \(asked names unknown landmark 'elbow'\)$"):
        Annotations.load(saved)
