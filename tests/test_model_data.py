"""Training crops from the simulated studio and the on-disk training-set format (no torch)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from acquisition.studio.enclosure import WallFinish
from inference.model.studio_data import StudioCropSpec, random_appearance, studio_crop_batches
from inference.model.training_set import (
    CropBatch,
    load_training_set,
    read_manifest,
    write_training_set,
)

TINY = StudioCropSpec(
    crop_size=32,
    n_groups=2,
    scenes_per_group=1,
    frames_per_scene=2,
    scene_frames=20,
    cameras_per_group=4,
    downscale=4,
    seed=3,
)


@pytest.fixture(scope="module")
def batches() -> list[CropBatch]:
    return list(studio_crop_batches(TINY))


def test_studio_crops_are_labelled_inside_the_crop_and_deterministic(batches):
    assert len(batches) == 2
    for batch in batches:
        assert batch.images.shape[1:] == (32, 32, 3) and batch.images.dtype == np.uint8
        seen = batch.points[batch.visible]
        assert np.all((seen >= -0.5) & (seen < 31.5))
        assert np.all(batch.visible.sum(axis=1) >= 1)
    again = next(iter(studio_crop_batches(TINY)))
    assert np.array_equal(again.images, batches[0].images)  # deterministic in the seed


def test_random_looks_span_fur_shades_walls_lights_and_noise():
    rng = np.random.default_rng(0)
    looks = [random_appearance(rng) for _ in range(60)]
    fur = np.array([look.fur_rgb for look, _, _ in looks])
    assert fur.mean(axis=1).min() < 70 and fur.mean(axis=1).max() > 150
    assert {finish for _, finish, _ in looks} == set(WallFinish)
    walls = [look.wall_rgb for look, _, _ in looks]
    assert None in walls and len({w for w in walls if w is not None}) > 30
    elevations = np.array([look.light_unit[2] for look, _, _ in looks])
    assert elevations.min() < 0.7 and elevations.max() > 0.95
    noise = np.array([sigma for _, _, sigma in looks])
    assert noise.min() < 1.5 and noise.max() > 5.0


def test_training_set_round_trip_and_manifest(tmp_path, batches):
    manifest = write_training_set(tmp_path / "set", batches, source={"test": True})
    assert manifest["crop_size"] == 32 and [s["count"] for s in manifest["shards"]] == [
        len(b.images) for b in batches
    ]
    read, data = load_training_set(tmp_path / "set")
    assert read == json.loads((tmp_path / "set" / "manifest.json").read_text())
    assert np.array_equal(data.images, np.concatenate([b.images for b in batches]))
    assert data.points.dtype == np.float32 and data.visible.dtype == bool


def _manifest(tmp_path, batches, **changes):
    directory = tmp_path / "set"
    write_training_set(directory, batches[:1])
    path = directory / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.update(changes)
    path.write_text(json.dumps(manifest))
    return directory, path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"format": "other"}, r"format must be 'oms-pose-crops', got 'other'"),
        ({"version": 2}, r"version must be 1, got 2"),
        ({"crop_size": 4}, r"crop_size must be an integer >= 8, got 4"),
        ({"landmarks": ["nose"]}, r"landmarks must be \[.*\], got \['nose'\]"),
        ({"shards": []}, r"shards must be a non-empty list, got \[\]"),
        (
            {"shards": [{"file": "gone.npz", "count": 1}]},
            r"shards\[0\]\.file 'gone\.npz' does not exist",
        ),
    ],
)
def test_a_bad_manifest_is_refused_naming_the_field(tmp_path, batches, changes, message):
    directory, path = _manifest(tmp_path, batches, **changes)
    with pytest.raises(ValueError, match=f"^{path}: {message}$"):
        read_manifest(directory)


def test_a_shard_of_another_crop_size_and_a_missing_manifest_are_refused(tmp_path, batches):
    directory, _ = _manifest(tmp_path, batches, crop_size=64)
    with pytest.raises(
        ValueError,
        match=r"^shard-00000\.npz: crops are 32 px, the manifest says crop_size 64 \(shards\[0\]\)$",
    ):
        load_training_set(directory)
    with pytest.raises(ValueError, match=r"no training-set manifest \(expected manifest\.json in "):
        read_manifest(tmp_path / "nothing")


def test_crop_batches_refuse_bad_shapes():
    with pytest.raises(ValueError, match=r"^points must be \(2, 13, 2\), got \(2, 12, 2\)$"):
        CropBatch(np.zeros((2, 8, 8, 3), np.uint8), np.zeros((2, 12, 2)), np.zeros((2, 13), bool))
    with pytest.raises(ValueError, match=r"^crops must be square, got \(8, 6\)$"):
        CropBatch(np.zeros((2, 8, 6, 3), np.uint8), np.zeros((2, 13, 2)), np.zeros((2, 13), bool))
