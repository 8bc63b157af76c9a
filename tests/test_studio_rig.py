"""The generated paper-studio rig: layout, aim and coverage."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from inference.geometry import studio_rig
from inference.geometry.studio_rig import (
    ENCLOSURE_SIZE_M,
    IMAGE_SIZE,
    PINHOLE_FOCAL_PX,
    Ring,
    Wall,
    enclosure_center,
    interior_bounds,
    studio_mounts,
)

# A grid over the interior, 15 cm in from every face (the walls themselves hold cameras).
GRID_INSET_M = 0.15
MIN_VOLUME_FRACTION = 0.5


def _interior_grid(points_per_axis: int = 9) -> np.ndarray:
    lo, hi = interior_bounds()
    axes = [
        np.linspace(a + GRID_INSET_M, b - GRID_INSET_M, points_per_axis)
        for a, b in zip(lo, hi, strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _inside_image(uv: np.ndarray) -> np.ndarray:
    width, height = IMAGE_SIZE
    with np.errstate(invalid="ignore"):
        return (
            (uv[..., 0] >= 0)
            & (uv[..., 0] <= width - 1)
            & (uv[..., 1] >= 0)
            & (uv[..., 1] <= height - 1)
        )


def test_world_frame_constants() -> None:
    lo, hi = interior_bounds()
    assert ENCLOSURE_SIZE_M == (2.45, 2.45, 2.75)
    np.testing.assert_allclose(lo, [-1.225, -1.225, 0.0])
    np.testing.assert_allclose(hi, [1.225, 1.225, 2.75])
    np.testing.assert_allclose(enclosure_center(), [0.0, 0.0, 1.375])


def test_paper_rig_has_62_cameras_16_per_wall_and_14_on_the_gate_wall() -> None:
    mounts = studio_mounts(62)
    per_wall = collections.Counter(m.wall for m in mounts)
    assert per_wall == {Wall.GATE: 14, Wall.EAST: 16, Wall.NORTH: 16, Wall.WEST: 16}
    assert collections.Counter(m.ring for m in mounts) == {Ring.LOWER: 31, Ring.UPPER: 31}
    # every camera hangs on its own wall's plane, inside the enclosure's extent
    axis_and_value = {
        Wall.GATE: (1, -1.225),
        Wall.EAST: (0, 1.225),
        Wall.NORTH: (1, 1.225),
        Wall.WEST: (0, -1.225),
    }
    for m in mounts:
        axis, value = axis_and_value[m.wall]
        assert m.position[axis] == pytest.approx(value), m
        assert all(abs(c) <= 1.225 + 1e-12 for c in m.position[:2]), m


def test_paper_rig_names_order_and_intrinsics() -> None:
    rig = studio_rig()
    assert rig.names == [f"cam_{i}" for i in range(1, 63)]
    for cam in rig:
        assert cam.size == (1280, 1024)
        np.testing.assert_allclose(cam.matrix, [[787.0, 0, 640], [0, 787.0, 512], [0, 0, 1]])
        assert cam.distortion.shape == (4,) and not cam.fisheye
        assert -0.2 < cam.distortion[0] < 0 and 0 <= cam.distortion[1] < 0.1
        assert cam.distortion[2] == cam.distortion[3] == 0.0


def test_neighbours_are_about_35_cm_apart() -> None:
    rig = studio_rig()
    centres = rig.centers
    for ring in Ring:
        idx = [i for i, m in enumerate(studio_mounts(62)) if m.ring is ring]
        ring_centres = centres[idx]
        gaps = np.linalg.norm(np.diff(np.vstack([ring_centres, ring_centres[:1]]), axis=0), axis=1)
        # 2.45/8 m on the grid, twice that across the gate
        assert np.all(gaps > 0.28) and np.all(gaps < 0.65)
        assert np.median(gaps) == pytest.approx(0.306, abs=0.01)


def test_corner_cameras_look_at_45_degrees() -> None:
    mounts = studio_mounts(62)
    rig = studio_rig()
    corners = [i for i, m in enumerate(mounts) if m.corner]
    assert len(corners) == 8
    for i in corners:
        axis = rig[i].rotation[2]  # optical axis in world coordinates
        assert abs(abs(axis[0]) - abs(axis[1])) < 1e-9
        position = np.array(mounts[i].position)
        assert np.dot(axis[:2], -position[:2]) > 0  # into the enclosure


def test_lower_ring_looks_up_and_upper_ring_looks_down() -> None:
    rig = studio_rig()
    for cam, mount in zip(rig, studio_mounts(62), strict=True):
        pitch = cam.rotation[2][2]
        assert (pitch > 0) if mount.ring is Ring.LOWER else (pitch < 0), mount.name


@pytest.mark.parametrize("n_cameras", [2, 3, 8, 16, 32, 62])
@pytest.mark.parametrize("fisheye", [False, True])
def test_every_camera_sees_the_centre_and_much_of_the_volume(n_cameras: int, fisheye: bool) -> None:
    rig = studio_rig(n_cameras, fisheye=fisheye)
    assert len(rig) == n_cameras
    centre_uv = rig.project(enclosure_center())
    assert np.all(_inside_image(centre_uv)), centre_uv
    inside = _inside_image(rig.project(_interior_grid()))
    fraction_seen = inside.mean(axis=1)
    assert np.all(fraction_seen >= MIN_VOLUME_FRACTION), dict(
        zip(rig.names, fraction_seen.round(2), strict=True)
    )


@pytest.mark.parametrize("n_cameras", [8, 16, 32, 62])
def test_every_interior_point_is_seen_by_at_least_two_cameras(n_cameras: int) -> None:
    inside = _inside_image(studio_rig(n_cameras).project(_interior_grid()))
    assert inside.sum(axis=0).min() >= 2


@pytest.mark.parametrize("n_cameras", [8, 16, 32])
def test_small_rigs_spread_uniformly_over_both_rings(n_cameras: int) -> None:
    mounts = studio_mounts(n_cameras)
    assert [m.name for m in mounts] == [f"cam_{i}" for i in range(1, n_cameras + 1)]
    assert collections.Counter(m.ring for m in mounts) == {
        Ring.LOWER: n_cameras // 2,
        Ring.UPPER: n_cameras // 2,
    }
    per_wall = collections.Counter(m.wall for m in mounts)
    assert set(per_wall.values()) == {n_cameras // 4}
    rig = studio_rig(n_cameras)
    lower = rig.centers[: n_cameras // 2]
    # equal steps along the perimeter: the L1 distance between neighbours on a square ring
    steps = np.abs(np.diff(np.vstack([lower, lower[:1]]), axis=0))[:, :2].sum(axis=1)
    np.testing.assert_allclose(steps, 4 * 2.45 / (n_cameras // 2))


def test_fisheye_rig_uses_the_fisheye_model_with_a_shorter_focal_length() -> None:
    rig = studio_rig(8, fisheye=True)
    for cam in rig:
        assert cam.fisheye and cam.distortion.shape == (4,)
        assert cam.focal < PINHOLE_FOCAL_PX


def test_deterministic() -> None:
    a, b = studio_rig(), studio_rig()
    np.testing.assert_array_equal(a.extrinsics, b.extrinsics)
    assert a.names == b.names


@pytest.mark.parametrize(
    ("bad", "shown"),
    [(1, "1"), (0, "0"), (-5, "-5"), (8.0, "8.0"), ("8", "'8'"), (True, "True"), (None, "None")],
)
def test_bad_camera_count_raises(bad: object, shown: str) -> None:
    with pytest.raises(ValueError, match=f"^n_cameras must be an integer >= 2, got {shown}$"):
        studio_rig(bad)  # type: ignore[arg-type]
