"""Ground truth of the simulated studio: projection through the rig and occlusion flags."""

from __future__ import annotations

import numpy as np
import pytest
from studio_scenes import looking_at, standing_pose, static_scene, two_view_rig

from acquisition.studio.enclosure import Barrel, Enclosure
from acquisition.studio.ground_truth import landmark_visibility, scene_ground_truth
from acquisition.studio.raycast import barrel_entry, box_exit, capsule_entry
from acquisition.studio.render import StudioRenderer, scaled_rig
from acquisition.studio.scene import simulate_scene
from inference.geometry.studio_rig import studio_rig

HEAD, HIP = 1, 7


def brute_force_entry(direction: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float) -> float:
    """First t on a fine grid where the ray from the origin is inside the capsule."""
    t = np.linspace(0.0, 10.0, 200_001)
    p = t[:, None] * direction
    s = np.clip((p - a) @ (b - a) / max((b - a) @ (b - a), 1e-300), 0.0, 1.0)
    inside = np.linalg.norm(p - a - s[:, None] * (b - a), axis=-1) <= radius
    return float(t[np.argmax(inside)]) if inside.any() else np.inf


def test_capsule_entry_matches_a_brute_force_march() -> None:
    rng = np.random.default_rng(3)
    for _ in range(40):
        a = rng.uniform([-1, -1, 3], [1, 1, 6])
        b = a if rng.random() < 0.2 else a + rng.normal(size=3) * 0.8
        radius = float(rng.uniform(0.05, 0.6))
        direction = np.array([*rng.uniform(-0.3, 0.3, 2), 1.0])
        expected = brute_force_entry(direction, a, b, radius)
        got = float(capsule_entry(np.zeros(3), direction, a, b, radius))
        if np.isinf(expected):
            assert np.isinf(got) or abs(got - expected) < 1e-3
        else:
            assert got == pytest.approx(expected, abs=2e-4)


def test_capsule_behind_the_ray_is_missed() -> None:
    assert np.isinf(
        capsule_entry(
            np.zeros(3),
            np.array([0.0, 0.0, 1.0]),
            np.array([0, 0, -3.0]),
            np.array([0, 0, -2.0]),
            0.5,
        )
    )


def test_barrel_and_box_intersections() -> None:
    origin = np.array([-1.0, 0.0, 0.5])
    t, which = barrel_entry(origin, np.array([1.0, 0.0, 0.0]), np.array([[0.0, 0.0, 0.25, 0.6]]))
    assert which == 0 and t == pytest.approx(0.75)
    t, which = barrel_entry(origin, np.array([1.0, 0.0, 0.0]), np.array([[0.0, 0.0, 0.25, 0.4]]))
    assert which == -1 and np.isinf(t)
    t, face = box_exit(
        origin, np.array([0.0, 0.0, -2.0]), np.array([-1.2, -1.2, 0.0]), np.array([1.2, 1.2, 2.75])
    )
    assert t == pytest.approx(0.25) and face == 4


def test_ground_truth_is_the_projection_of_the_pose_through_the_rig() -> None:
    scene = simulate_scene(20, n_animals=2, seed=4)
    rig = studio_rig(6)
    points2d, visible = scene_ground_truth(scene, rig)
    assert points2d.shape == (20, 6, 2, 13, 2) and visible.shape == (20, 6, 2, 13)
    for v, camera in enumerate(rig):
        np.testing.assert_array_equal(points2d[:, v], camera.project(scene.points3d))
    assert visible.any() and not visible.all()


def test_a_body_between_camera_and_landmark_hides_it_from_that_camera_only() -> None:
    subject = standing_pose(np.array([0.3, 0.3, 0.75]))
    rig = two_view_rig(subject[HEAD])
    alone = static_scene([subject])
    assert scene_ground_truth(alone, rig)[1][0, :, 0, HEAD].tolist() == [True, True]
    # A second animal whose trunk sits on cam_a's line of sight to the subject's head.
    cam_a = rig["cam_a"].center
    on_line = cam_a + 0.45 * (subject[HEAD] - cam_a)
    blocker = standing_pose(np.zeros(3))
    blocker += on_line - (blocker[2] + blocker[7]) / 2
    scene = static_scene([subject, blocker])
    _, visible = scene_ground_truth(scene, rig)
    assert visible[0, :, 0, HEAD].tolist() == [False, True]
    # The rendered image agrees: cam_a sees the blocker at the head's pixel, cam_b the subject.
    renderer = StudioRenderer(rig, scene.enclosure, noise_sigma_dn=0.0)
    for v, expected_owner in ((0, 1), (1, 0)):
        u, w = np.rint(rig[v].project(subject[HEAD])).astype(int)
        assert renderer.animal_mask(scene, v, 0)[w, u] == expected_owner


def test_a_barrel_hides_what_is_behind_it() -> None:
    subject = standing_pose(np.array([0.4, 0.2, 0.75]))
    rig = two_view_rig(subject[HIP])
    cam_a = rig["cam_a"].center
    middle = cam_a + 0.5 * (subject[HIP] - cam_a)
    enclosure = Enclosure(barrels=(Barrel(float(middle[0]), float(middle[1]), 0.2, 1.2),))
    scene = static_scene([subject], enclosure)
    _, visible = scene_ground_truth(scene, rig)
    assert visible[0, :, 0, HIP].tolist() == [False, True]
    renderer = StudioRenderer(rig, enclosure, noise_sigma_dn=0.0)
    u, w = np.rint(rig[0].project(subject[HIP])).astype(int)
    assert renderer.animal_mask(scene, 0, 0)[w, u] == -1


def test_own_body_part_hides_a_landmark_only_seen_end_on() -> None:
    subject = standing_pose(np.array([0.0, 0.0, 0.75]))
    capsules = static_scene([subject]).capsules(0)
    hand, shoulder = subject[4], subject[3]
    arm = (hand - shoulder) / np.linalg.norm(hand - shoulder)
    side = np.cross(arm, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    beside = looking_at("beside", tuple(hand + 1.0 * side), hand)
    end_on = looking_at("end_on", tuple(shoulder - 1.0 * arm), hand)  # looks down the arm
    for camera, expected in ((beside, True), (end_on, False)):
        assert (
            landmark_visibility(camera, subject[None], capsules, np.zeros((0, 4)))[0, 4] == expected
        )


def test_out_of_frame_and_behind_camera_are_not_visible() -> None:
    subject = standing_pose(np.array([0.3, 0.3, 0.75]))
    rig = two_view_rig(np.array([0.3, 0.3, 0.75]))
    capsules = static_scene([subject]).capsules(0)
    behind = rig["cam_a"].center - np.array([0.5, 0.0, 0.0])  # cam_a looks along +x
    aside = rig["cam_a"].center + np.array([0.2, 3.0, 0.0])
    visible = landmark_visibility(
        rig["cam_a"], np.stack([behind, aside]), capsules, np.zeros((0, 4))
    )
    assert visible.tolist() == [False, False]


@pytest.mark.parametrize("fisheye", [False, True])
def test_visible_landmarks_fall_on_their_animal_in_the_image(fisheye: bool) -> None:
    scene = simulate_scene(6, n_animals=2, seed=9)
    rig = scaled_rig(
        studio_rig(62, fisheye=fisheye).subset(["cam_3", "cam_20", "cam_35", "cam_50"]), 4
    )
    points2d, visible = scene_ground_truth(scene, rig)
    renderer = StudioRenderer(rig, scene.enclosure, noise_sigma_dn=0.0, cache_cameras=4)
    hits = total = 0
    for f in (0, 5):
        for v in range(len(rig)):
            mask = renderer.animal_mask(scene, v, f)
            for animal in range(2):
                seen = visible[f, v, animal]
                u, w = np.rint(points2d[f, v, animal, seen]).astype(int).T
                hits += int(np.sum(mask[w, u] == animal))
                total += int(seen.sum())
    assert total > 20
    assert hits >= 0.95 * total
