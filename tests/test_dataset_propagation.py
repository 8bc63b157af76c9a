import numpy as np
import pytest

from acquisition.studio import scene_ground_truth
from inference.dataset.augmentation import AUGMENTATIONS, augment, augmentation_matrix
from inference.dataset.propagation import Labels, amplification, occluded, propagate
from inference.dataset.training_export import write_label_training_set
from inference.geometry import studio_rig
from inference.geometry.skeleton import MACAQUE
from inference.model.training_set import load_training_set
from tests.dataset_helpers import simulated_annotations, small_studio


@pytest.fixture(scope="module")
def propagated():
    scene, _, _ = small_studio()
    rig = studio_rig(16)
    rng = np.random.default_rng(2)
    annotations, _ = simulated_annotations(scene, rig, np.arange(0, 60, 4), rng, sigma_px=2.5)
    return scene, rig, annotations, propagate(annotations, rig)


def test_propagated_labels_match_ground_truth(propagated):
    scene, rig, annotations, labels = propagated
    gt2d, visible = scene_ground_truth(scene, rig)
    v = rig.indices_of(list(labels.cameras))
    truth, true_visible = gt2d[labels.frames, v, 0], visible[labels.frames, v, 0]
    new = labels.visible & ~labels.annotated
    error = np.linalg.norm(labels.points - truth, axis=-1)[new]
    assert np.median(error) < 4.0 and np.percentile(error, 95) < 12.0
    assert true_visible[new].mean() > 0.7  # the body model agrees with the renderer's visibility
    amp = amplification(labels)
    assert amp["annotated_images"] == np.isfinite(annotations.points[..., 0]).any(axis=1).sum()
    assert amp["image_amplification"] > 2.5  # 4 of 16 views annotated


def test_labels_round_trip(propagated, tmp_path):
    *_, labels = propagated
    labels.save(tmp_path / "labels.npz")
    again = Labels.load(tmp_path / "labels.npz")
    assert again.cameras == labels.cameras
    np.testing.assert_array_equal(again.points, labels.points)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match=r"bad\.npz: not a labels file of 'oms dataset propagate'"):
        Labels.load(tmp_path / "bad.npz")


def test_a_limb_between_camera_and_landmark_occludes_it():
    pose = np.zeros((13, 3))
    pose[:, 0] = np.linspace(-0.3, 0.3, 13)  # a line of landmarks along x, at z = 0
    pose[MACAQUE.index("neck")] = [0.0, 0.0, 0.0]
    pose[MACAQUE.index("hip")] = [0.3, 0.0, 0.0]  # the trunk capsule, radius 0.075
    pose[MACAQUE.index("nose")] = [0.15, 0.0, -0.5]  # below the trunk
    camera = np.array([0.15, 0.0, 3.0])  # above: the trunk hides the nose
    hidden = occluded(camera, pose)
    assert hidden[MACAQUE.index("nose")]
    assert not occluded(np.array([0.15, 0.0, -3.0]), pose)[MACAQUE.index("nose")]
    assert not hidden[MACAQUE.index("neck")]  # a landmark is never hidden by its own limbs


def _blob_image(size, point):
    image = np.zeros((size, size, 3), np.uint8)
    x, y = np.rint(point).astype(int)
    image[y - 1 : y + 2, x - 1 : x + 2] = 255
    return image


@pytest.mark.parametrize("name", AUGMENTATIONS)
def test_augmented_points_follow_the_image(name):
    size = 96
    points = np.tile([[40.0, 52.0]], (13, 1))
    image = _blob_image(size, points[0])
    out, moved, seen = augment(image, points, np.ones(13, bool), name)
    ys, xs = np.nonzero(out[..., 0] > 60)
    np.testing.assert_allclose([xs.mean(), ys.mean()], moved[0], atol=0.6)
    assert seen.all()


def test_the_nine_transforms_and_the_flip_swaps_sides():
    assert len(AUGMENTATIONS) == 9
    m = augmentation_matrix("shift_right", 100)
    np.testing.assert_allclose(m[:, 2], [20.0, 0.0])
    points = np.zeros((13, 2))
    points[:, 0] = np.arange(13) * 5.0
    visible = np.ones(13, bool)
    visible[MACAQUE.index("right_hand")] = False
    _, flipped, seen = augment(np.zeros((96, 96), np.uint8), points, visible, "flip")
    right, left = MACAQUE.index("right_hand"), MACAQUE.index("left_hand")
    assert flipped[left, 0] == 95.0 - points[right, 0] and not seen[left] and seen[right]
    _, moved, seen = augment(np.zeros((96, 96), np.uint8), points, np.ones(13, bool), "shift_left")
    assert not seen[moved[:, 0] < -0.5].any() and seen[moved[:, 0] >= 0].all()
    with pytest.raises(
        ValueError, match=r"^unknown augmentation 'twist'; expected one of rotate\+30, rotate-30, "
    ):
        augmentation_matrix("twist", 96)


def test_training_set_in_the_model_format(propagated, tmp_path):
    scene, _, _, _ = propagated
    _, rig, frames = small_studio()
    rng = np.random.default_rng(4)
    annotations, _ = simulated_annotations(scene, rig, [10, 30], rng, sigma_px=1.0)
    labels = propagate(annotations, rig)
    manifest = write_label_training_set(tmp_path / "set", labels, frames, crop_size=64)
    loaded, batch = load_training_set(tmp_path / "set")
    assert loaded == manifest and batch.images.shape[1:] == (64, 64, 3)
    usable = (labels.visible.sum(axis=1) >= 2).sum()
    assert len(batch.images) == usable * 10  # each crop and its nine augmentations
    first = batch.visible[0]
    assert first.any() and np.all((batch.points[0][first] >= -0.5) & (batch.points[0][first] < 64))
    with pytest.raises(ValueError, match=r"^crop_size must be a multiple of 8 and >= 8, got 60$"):
        write_label_training_set(tmp_path / "x", labels, frames, crop_size=60)
