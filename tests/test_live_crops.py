"""Crop planning from the animal's 3D position, the foreground locator, the provider choice."""

import numpy as np
import pytest

from acquisition.studio import simulate_scene
from inference.geometry import studio_rig
from inference.workers import (
    ForegroundLocator,
    best_providers,
    crop_window,
    estimate_from_pose,
    plan_crops,
)
from inference.workers.crop_plan import AnimalEstimate
from inference.workers.sim_tap import render_frames
from tests.live_pose_helpers import small_rig

SCENE = simulate_scene(12, seed=3)


def test_crops_hold_the_projected_animal_and_shrink_with_distance():
    rig = studio_rig(16)
    for k in range(0, SCENE.n_frames, 4):
        points = SCENE.points3d[k, 0]
        estimate = estimate_from_pose(points, k)
        boxes = plan_crops(list(rig), estimate, crop_scale=1.3)
        assert len(boxes) >= 8  # the studio's cameras look at the middle of the enclosure
        for name, box in boxes.items():
            camera = rig[name]
            uv = camera.project(points)
            inside = (uv >= [box.x0, box.y0]) & (uv <= [box.x0 + box.side, box.y0 + box.side])
            assert inside.all(), name
            depth = camera.world_to_camera(estimate.centre[None])[0, 2]
            assert box.side >= round(1.3 * camera.focal * 0.25 / depth), name  # the smallest animal


def test_a_mask_estimate_is_sized_by_distance_alone():
    rig = studio_rig(8)
    centre = np.nanmean(SCENE.points3d[0, 0], axis=0)
    boxes = {c.name: crop_window(c, AnimalEstimate(centre, 0.7, "masks", 0), 1.3) for c in rig}
    assert sum(b is not None for b in boxes.values()) >= 6
    for camera in rig:
        box = boxes[camera.name]
        if box is None:
            continue
        depth = camera.world_to_camera(centre[None])[0, 2]
        assert box.side == pytest.approx(1.3 * camera.focal * 0.7 / depth, abs=1.0)
        u, v = camera.project(centre[None])[0]
        assert (
            abs(box.x0 + box.side / 2 - 0.5 - u) <= 1 and abs(box.y0 + box.side / 2 - 0.5 - v) <= 1
        )


def test_a_camera_behind_or_beside_the_animal_gets_no_crop():
    camera = studio_rig(8)[0]
    behind = AnimalEstimate(camera.center - camera.rotation.T @ [0.0, 0.0, 1.0], 0.7, "pose", 0)
    assert crop_window(camera, behind, 1.3) is None
    ahead = camera.center + camera.rotation.T @ [0.0, 0.0, 3.0]
    assert crop_window(camera, AnimalEstimate(ahead, 0.7, "pose", 0), 1.3) is not None
    far_right = camera.center + camera.rotation.T @ [40.0, 0.0, 3.0]
    assert crop_window(camera, AnimalEstimate(far_right, 0.7, "pose", 0), 1.3) is None


def test_a_pose_with_too_few_landmarks_gives_no_estimate_and_extent_is_clipped():
    points = np.full((13, 3), np.nan)
    points[:3] = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]
    assert estimate_from_pose(points, 0) is None
    points[3] = [5.0, 0, 0]  # a stray landmark
    assert estimate_from_pose(points, 0).extent_m == 1.5


def test_the_foreground_centroid_finds_the_rendered_animal():
    rig = small_rig(8)
    frames = render_frames(rig, SCENE.n_frames, SCENE.seed)
    locator = ForegroundLocator(list(rig))
    errors = []
    for k in range(SCENE.n_frames):
        centroids = {}
        for i, name in enumerate(rig.names):
            centroid = locator.update(name, frames[k, i])
            if centroid is not None:
                centroids[name] = centroid
        estimate = locator.locate(centroids, k)
        if k >= 2:
            assert estimate is not None and estimate.source == "masks"
            errors.append(
                np.linalg.norm(estimate.centre - np.nanmean(SCENE.points3d[k, 0], axis=0))
            )
    assert np.median(errors) < 0.3  # metres: MASK_EXTENT_M's crop (1.56 m) still holds the animal


@pytest.mark.parametrize("seed", [0, 2])
def test_a_mask_estimate_crops_the_whole_animal_in_every_view(seed):
    """Start-up acquisition as in the demo: each host's worker finds the animal from its
    own views' running backgrounds, learned with the animal already in view, and its crops
    must hold every landmark in the frame (a crop that cuts the hindquarters off gives a
    first pose with them 0.4 m away, which the crops around that pose then lock in)."""
    from acquisition.studio import scene_ground_truth
    from acquisition.studio.sim_rig import camera_blocks
    from inference.workers.crop_plan import DEFAULT_EXTENT_M, MASK_EXTENT_M

    rig, n = small_rig(8), 12
    frames = render_frames(rig, n, seed)
    truth, _ = scene_ground_truth(simulate_scene(n, seed=seed), rig)
    held = {MASK_EXTENT_M: 0, DEFAULT_EXTENT_M: 0}
    views = 0
    for block in camera_blocks(len(rig), 2):
        locator = ForegroundLocator([rig[c] for c in block])
        for k in range(n):
            centroids = {}
            for c in block:
                centroid = locator.update(rig.names[c], frames[k, c])
                if centroid is not None:
                    centroids[rig.names[c]] = centroid
            estimate = locator.locate(centroids, k)
            if estimate is None:
                continue
            assert estimate.extent_m == MASK_EXTENT_M
            for c in block:
                points = truth[k, c, 0]
                width, height = rig[c].size
                points = points[np.all((points >= 0) & (points < [width, height]), axis=-1)]
                if not len(points):
                    continue
                views += 1
                for extent in held:
                    box = crop_window(rig[c], AnimalEstimate(estimate.centre, extent, "masks", k), 1.3)
                    if box is not None:
                        corner = np.array([box.x0, box.y0])
                        held[extent] += bool(np.all((points >= corner) & (points < corner + box.side)))
    assert views >= 60
    assert held[MASK_EXTENT_M] == views, (held, views)
    assert held[DEFAULT_EXTENT_M] < 0.8 * views  # the animal's own extent would not do: the test bites


def test_foreground_needs_two_views_and_rejects_bad_settings():
    rig = small_rig(2)
    locator = ForegroundLocator(list(rig))
    assert locator.locate({rig.names[0]: np.array([80.0, 64.0])}, 0) is None
    with pytest.raises(ValueError, match=r"^foreground scale must be an integer >= 1, got 0$"):
        ForegroundLocator(list(rig), scale=0)
    with pytest.raises(ValueError, match=r"^foreground learning_rate must be in \(0, 1\], got 2$"):
        ForegroundLocator(list(rig), learning_rate=2)


def test_best_provider_prefers_tensorrt_then_cuda_and_always_keeps_cpu():
    gpu = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert best_providers(available=gpu) == gpu
    assert (
        best_providers(available=["CUDAExecutionProvider", "CPUExecutionProvider"])[0]
        == "CUDAExecutionProvider"
    )
    assert best_providers(available=["AzureExecutionProvider", "CPUExecutionProvider"]) == [
        "CPUExecutionProvider"
    ]
    assert best_providers("cuda", available=gpu) == [
        "CUDAExecutionProvider",
        "CPUExecutionProvider",
    ]
    with pytest.raises(
        ValueError,
        match=r"^ONNX Runtime provider 'cuda' is not installed here; installed: CPUExecutionProvider$",
    ):
        best_providers("cuda", available=["CPUExecutionProvider"])


def test_the_workers_mono8_crop_is_the_runtimes_crop():
    from acquisition.cameras.protocol import PixelFormat
    from inference.model import CropBox, crop_frame
    from inference.workers.worker import _crop_view

    image = np.random.default_rng(1).integers(0, 256, (128, 160), dtype=np.uint8)

    class Frame:
        pixels = image
        pixel_format = "Mono8"

    for box in (CropBox(10, 20, 64), CropBox(-30, -10, 90), CropBox(120, 100, 17)):
        np.testing.assert_array_equal(_crop_view(Frame, box, 32), crop_frame(image, PixelFormat.MONO8, box, 32))
