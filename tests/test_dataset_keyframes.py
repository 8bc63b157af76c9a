import numpy as np
import pytest

from inference.dataset.keyframes import (
    centre_speed,
    centre_track,
    distribution_distance,
    foreground_masks,
    keyframe_count,
    mask_centroids,
    select_keyframes,
    uniform_keyframes,
)
from tests.dataset_helpers import small_studio


def _track(n_animals):
    scene, rig, frames = small_studio(n_animals=n_animals)
    views = [frames.stack(c) for c in rig.names]
    backgrounds = [frames.background(c)[None] for c in rig.names]
    return scene, centre_track(views, rig, backgrounds, n_animals=n_animals)


def test_centre_track_follows_the_animal():
    scene, track = _track(1)
    truth = scene.points3d[:, 0].mean(axis=1)
    error = np.linalg.norm(track.centres[:, 0] - truth, axis=-1)
    assert np.isfinite(error).all()
    assert np.median(error) < 0.2  # the silhouettes' centroid is not the landmarks' mean
    # the speed it gives follows the true centre's
    speed = centre_speed(track.centres, scene.fps)
    true_speed = centre_speed(truth, scene.fps)
    assert abs(np.median(speed) - np.median(true_speed)) < 0.3


def test_two_animals_are_separated():
    scene, track = _track(2)
    truth = scene.points3d.mean(axis=2)  # (F, 2, 3)
    same = np.linalg.norm(track.centres - truth, axis=-1).mean(axis=1)
    crossed = np.linalg.norm(track.centres[:, ::-1] - truth, axis=-1).mean(axis=1)
    best = np.minimum(same, crossed)
    assert np.nanmedian(best) < 0.3
    assert np.isfinite(best).mean() > 0.8  # 2 views must see both apart


def test_foreground_of_an_empty_view_is_empty():
    rng = np.random.default_rng(0)
    frames = np.clip(100 + rng.normal(0, 2, (20, 64, 80)), 0, 255).astype(np.uint8)
    masks = foreground_masks(frames)
    assert masks.sum() < 10
    assert np.isnan(mask_centroids(masks[0])).all()
    frames[5:, 20:40, 30:50] = 250  # an object appears
    centroid = mask_centroids(foreground_masks(frames, frames[:3])[10])
    np.testing.assert_allclose(centroid[0], [39.5, 29.5], atol=0.6)


def test_keyframes_follow_speed_with_a_floor():
    speed = np.r_[np.zeros(100), np.ones(100)]
    keys = select_keyframes(speed, count=20, uniform_share=0.3)
    assert len(keys) == 20 == len(np.unique(keys))
    assert 0 < (keys < 100).sum() < (keys >= 100).sum()
    assert len(select_keyframes(speed, ratio=0.05)) == 10
    np.testing.assert_array_equal(uniform_keyframes(200, 4), [25, 75, 125, 175])


def test_distribution_distance():
    a = np.arange(100.0)
    assert distribution_distance(a, a) == 0.0
    assert distribution_distance(a + 100, a) == 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({}, "^give exactly one of count and ratio$"),
        ({"count": 0}, "^keyframe count must be an integer >= 1, got 0$"),
        ({"ratio": 1.5}, r"^keyframe ratio must be within \(0, 1\], got 1.5$"),
        ({"count": 11}, "^asked for 11 keyframes of a 10-frame sequence$"),
    ],
)
def test_keyframe_count_refuses(kwargs, message):
    with pytest.raises(ValueError, match=message):
        keyframe_count(10, **kwargs)


def test_bad_frames_are_refused():
    with pytest.raises(ValueError, match=r"^frame 0 must be \(H, W\) or \(H, W, 3\) uint8"):
        foreground_masks(np.zeros((3, 4, 4), dtype=np.float32))
    with pytest.raises(
        ValueError, match=r"^background subtraction needs at least 2 frames, got 1$"
    ):
        foreground_masks(np.zeros((1, 4, 4), dtype=np.uint8))
