"""The synthetic macaque's body and motion: sizes, FK, physical order of actions, scenes."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.studio.body import (
    MAX_MASS_KG,
    MIN_MASS_KG,
    REFERENCE_BONE_LENGTHS_M,
    BodySize,
    bone_vectors,
    forward_kinematics,
)
from acquisition.studio.enclosure import Enclosure, walls_of
from acquisition.studio.motion import ALLOWED_TRANSITIONS
from acquisition.studio.poses import Action
from acquisition.studio.scene import body_gap, keep_apart, simulate_scene
from inference.geometry.skeleton import MACAQUE

N_FRAMES = 2400  # 80 s at 30 Hz: long enough for every behaviour to come up


@pytest.fixture(scope="module")
def scenes() -> list:
    return [simulate_scene(N_FRAMES, seed=seed) for seed in range(4)]


@pytest.fixture(scope="module")
def pair_scenes() -> list:
    return [simulate_scene(900, n_animals=2, seed=seed) for seed in range(3)]


def test_forward_kinematics_keeps_lengths_whatever_the_directions() -> None:
    rng = np.random.default_rng(0)
    lengths = BodySize(10.0).bone_lengths_m
    points = forward_kinematics(rng.normal(size=(50, 3)), rng.normal(size=(50, 12, 3)), lengths)
    assert points.shape == (50, 13, 3)
    np.testing.assert_allclose(
        np.linalg.norm(bone_vectors(points), axis=-1), np.broadcast_to(lengths, (50, 12))
    )


def test_forward_kinematics_rejects_zero_direction() -> None:
    with pytest.raises(ValueError, match=r"^bone directions must be non-zero vectors$"):
        forward_kinematics(np.zeros(3), np.zeros((12, 3)), np.ones(12))


def test_body_scales_isometrically_with_mass() -> None:
    small, large = BodySize(MIN_MASS_KG), BodySize(MAX_MASS_KG)
    ratio = large.bone_lengths_m / small.bone_lengths_m
    np.testing.assert_allclose(ratio, (MAX_MASS_KG / MIN_MASS_KG) ** (1 / 3))
    np.testing.assert_allclose(large.capsule_radii_m / small.capsule_radii_m, ratio[0])
    np.testing.assert_allclose(BodySize(8.0).bone_lengths_m, REFERENCE_BONE_LENGTHS_M)


@pytest.mark.parametrize("mass", [5.0, 12.5, float("nan")])
def test_body_size_rejects_masses_outside_rhesus_range(mass: float) -> None:
    with pytest.raises(ValueError, match=r"^macaque mass must be within 5.5..12.0 kg, got "):
        BodySize(mass)


def test_limb_lengths_are_constant_over_a_scene(scenes: list) -> None:
    for scene in scenes:
        lengths = np.linalg.norm(bone_vectors(scene.points3d[:, 0]), axis=-1)
        np.testing.assert_allclose(
            lengths, np.broadcast_to(scene.sizes[0].bone_lengths_m, lengths.shape), atol=1e-9
        )


def test_sizes_are_drawn_per_animal_within_range(scenes: list, pair_scenes: list) -> None:
    masses = [s.mass_kg for scene in scenes + pair_scenes for s in scene.sizes]
    assert all(MIN_MASS_KG <= m <= MAX_MASS_KG for m in masses)
    assert len({scene.sizes[0].mass_kg for scene in scenes}) == len(scenes)
    assert all(scene.sizes[0] != scene.sizes[1] for scene in pair_scenes)


def test_animals_stay_inside_the_enclosure(scenes: list, pair_scenes: list) -> None:
    for scene in scenes + pair_scenes:
        enclosure = scene.enclosure
        assert np.all(scene.points3d >= enclosure.lower) and np.all(
            scene.points3d <= enclosure.upper
        )


def test_trajectories_range_over_the_enclosure(scenes: list) -> None:
    necks = np.concatenate([scene.points3d[:, 0, MACAQUE.root] for scene in scenes])
    half = Enclosure().half_width_m
    assert necks[:, 0].min() < -0.7 * half and necks[:, 0].max() > 0.7 * half
    assert necks[:, 1].min() < -0.7 * half and necks[:, 1].max() > 0.7 * half
    assert necks[:, 2].max() > 2.2  # up to the ceiling


def test_every_action_occurs(scenes: list) -> None:
    seen = set(np.concatenate([scene.actions[:, 0] for scene in scenes]).tolist())
    assert seen == {int(a) for a in Action}


def test_action_changes_follow_the_physical_order(scenes: list, pair_scenes: list) -> None:
    for scene in scenes + pair_scenes:
        for animal in range(scene.n_animals):
            labels = scene.actions[:, animal]
            changes = np.flatnonzero(np.diff(labels)) + 1
            for i in changes:
                before, after = Action(labels[i - 1]), Action(labels[i])
                assert after in ALLOWED_TRANSITIONS[before], (before, after, i)


def test_climbing_starts_standing_at_a_wall_and_supine_hangs_under_the_ceiling(
    scenes: list,
) -> None:
    for scene in scenes:
        labels = scene.actions[:, 0]
        neck = scene.points3d[:, 0, MACAQUE.root]
        half = scene.enclosure.half_width_m
        wall_gap = half - np.abs(neck[:, :2]).max(axis=-1)
        starts = np.flatnonzero((labels[1:] == Action.CLIMB) & (labels[:-1] == Action.STAND)) + 1
        assert starts.size
        assert np.all(wall_gap[starts - 1] < 0.45)
        supine = labels == Action.CLIMB_SUPINE
        steady = supine & np.roll(supine, 15) & np.roll(supine, -15)  # past the blend
        hands_feet = scene.points3d[steady, 0][:, [4, 6, 9, 11], 2]
        assert np.all(hands_feet.max(axis=-1) > scene.enclosure.height_m - 0.1)
        climbing = labels == Action.CLIMB
        steady = climbing & np.roll(climbing, 15) & np.roll(climbing, -15)
        assert np.all(wall_gap[steady] < 0.3)


def test_walking_speed_is_plausible(scenes: list) -> None:
    for scene in scenes:
        labels = scene.actions[:, 0]
        neck = scene.points3d[:, 0, MACAQUE.root, :2]
        speed = np.linalg.norm(np.diff(neck, axis=0), axis=-1) * scene.fps
        walking = (labels[1:] == Action.WALK) & (labels[:-1] == Action.WALK)
        assert 0.4 < np.median(speed[walking]) < 1.5
        assert np.percentile(speed[walking], 95) < 2.0
        assert speed.max() < 6.0  # jumps included


def test_two_animals_come_close_and_cross_paths(pair_scenes: list) -> None:
    for scene in pair_scenes:
        necks = scene.points3d[:, :, MACAQUE.root, :2]
        gap = np.linalg.norm(necks[:, 0] - necks[:, 1], axis=-1)
        assert gap.min() < 0.6
        # Paths cross: some segment of one floor track intersects some segment of the other.
        track = necks[::3]
        p, q = track[:-1, 0], track[1:, 0]
        r, s = track[:-1, 1], track[1:, 1]
        d1, d2 = q - p, s - r
        cross = d1[:, None, 0] * d2[None, :, 1] - d1[:, None, 1] * d2[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            rp = r[None] - p[:, None]
            t = (rp[..., 0] * d2[None, :, 1] - rp[..., 1] * d2[None, :, 0]) / cross
            u = (rp[..., 0] * d1[:, None, 1] - rp[..., 1] * d1[:, None, 0]) / cross
        assert np.any((t >= 0) & (t <= 1) & (u >= 0) & (u <= 1))


def test_same_seed_same_scene_other_seed_other_scene() -> None:
    a, b = simulate_scene(300, n_animals=2, seed=11), simulate_scene(300, n_animals=2, seed=11)
    assert (
        a.points3d.tobytes() == b.points3d.tobytes() and a.actions.tobytes() == b.actions.tobytes()
    )
    assert not np.array_equal(a.points3d, simulate_scene(300, n_animals=2, seed=12).points3d)


def test_a_longer_scene_starts_like_the_shorter_one() -> None:
    short, long = simulate_scene(40, seed=5), simulate_scene(400, seed=5)
    assert short.n_frames == 40 and long.n_frames == 400
    np.testing.assert_array_equal(short.actions, long.actions[:40])
    np.testing.assert_allclose(short.points3d, long.points3d[:40])


def test_single_frame_scene() -> None:
    scene = simulate_scene(1, seed=0)
    assert scene.points3d.shape == (1, 1, 13, 3) and scene.actions.shape == (1, 1)


def test_walls_have_inward_normals() -> None:
    for wall in walls_of(Enclosure()):
        mid = wall.point(wall.length_m / 2, 1.0)[:2]
        assert np.dot(-mid, wall.normal) > 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_frames": 0}, "^n_frames must be an integer >= 1, got 0$"),
        ({"n_frames": 2.5}, "^n_frames must be an integer >= 1, got 2.5$"),
        ({"n_frames": 5, "n_animals": 3}, "^n_animals must be 1 or 2, got 3$"),
        ({"n_frames": 5, "seed": -1}, "^seed must be an integer >= 0, got -1$"),
    ],
)
def test_bad_scene_arguments(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        simulate_scene(**kwargs)


def test_jumps_land_on_a_barrel_top_or_on_the_floor(scenes: list) -> None:
    landings = 0
    for scene in scenes:
        labels = scene.actions[:, 0]
        barrels = scene.enclosure.barrel_array()
        ends = np.flatnonzero((labels[:-1] == Action.JUMP) & (labels[1:] != Action.JUMP)) + 1
        for i in ends:
            settled = i + 20  # past the landing's blend
            if settled >= scene.n_frames or labels[settled] != labels[i]:
                continue
            pose = scene.points3d[settled, 0]
            if labels[i] == Action.SIT:
                hip = pose[7]
                on = np.hypot(*(hip[:2] - barrels[:, :2]).T) < barrels[:, 2]
                assert on.any() and abs(hip[2] - barrels[on, 3][0]) < 0.15
            else:
                assert labels[i] == Action.STAND and pose[[9, 11], 2].max() < 0.06
            landings += 1
    assert landings >= 3


def test_two_animals_do_not_merge(pair_scenes: list) -> None:
    for scene in pair_scenes:
        gap, _ = body_gap(scene.points3d[:, 0], scene.points3d[:, 1])
        assert np.mean(gap < 0.15) < 0.01


def test_keep_apart_pushes_an_overlapping_animal_aside() -> None:
    scene = simulate_scene(60, seed=2)
    first = scene.points3d[:, 0]
    overlapping = first + np.array([0.05, 0.0, 0.0])  # the same walk, 5 cm to the side
    moved = keep_apart(overlapping, first, scene.enclosure)
    gap, _ = body_gap(first, moved)
    assert gap.min() > 0.12
    np.testing.assert_allclose(bone_vectors(moved), bone_vectors(overlapping), atol=1e-12)
