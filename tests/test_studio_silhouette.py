"""Capsule pixel boxes bound every pixel whose ray hits the capsule, distortion included."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.studio.raycast import camera_capsule_depth
from acquisition.studio.render import pixel_rays, scaled_camera
from acquisition.studio.silhouette import capsule_pixel_boxes
from inference.geometry.studio_rig import studio_rig


def random_capsules(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsules in camera coordinates, some wide of the axis, some reaching behind the camera."""
    a = rng.uniform([-1.5, -1.2, -0.2], [1.5, 1.2, 2.0], size=(n, 3))
    b = a + rng.normal(scale=0.25, size=(n, 3))
    b[::5] = a[::5]  # spheres
    radius = rng.uniform(0.01, 0.1, size=n)
    return a, b, radius


@pytest.mark.parametrize("fisheye", [False, True])
def test_boxes_contain_every_hit_pixel(fisheye: bool) -> None:
    camera = scaled_camera(studio_rig(2, fisheye=fisheye)[0], 8)
    xy = pixel_rays(camera)
    x, y = xy[..., 0].astype(np.float64), xy[..., 1].astype(np.float64)
    a, b, radius = random_capsules(np.random.default_rng(1), 150)
    boxes = capsule_pixel_boxes(camera, a, b, radius)
    seen = 0
    for k in range(len(a)):
        hit = np.isfinite(camera_capsule_depth(x, y, a[k], b[k], radius[k]))
        rows, cols = np.nonzero(hit)
        if rows.size:
            seen += 1
            u0, v0, u1, v1 = boxes[k]
            assert u0 <= cols.min() and cols.max() < u1 and v0 <= rows.min() and rows.max() < v1, k
    assert seen > 30


def test_boxes_are_tight_for_a_capsule_in_view() -> None:
    camera = scaled_camera(studio_rig(2)[0], 8)
    a = np.array([[0.0, 0.0, 1.0]])
    boxes = capsule_pixel_boxes(camera, a, a + np.array([0.2, 0.0, 0.0]), np.array([0.05]))
    u0, v0, u1, v1 = boxes[0]
    assert (u1 - u0) * (v1 - v0) < 0.1 * camera.size[0] * camera.size[1]


def test_capsule_behind_the_camera_gets_an_empty_box() -> None:
    camera = scaled_camera(studio_rig(2)[0], 8)
    a = np.array([[0.0, 0.0, -1.0]])
    box = capsule_pixel_boxes(camera, a, a + np.array([0.0, 0.0, -0.3]), np.array([0.05]))[0]
    assert box[2] <= box[0] or box[3] <= box[1]
