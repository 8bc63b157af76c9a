"""The batched NumPy lens maths (refinement and the NumPy triangulation path) agree with
Camera, view by view, on a rig mixing every lens kind."""

from __future__ import annotations

import re

import numpy as np
import pytest

from inference.geometry.camera import Camera
from inference.geometry.lens_numpy import pixel_jacobian, undistort
from inference.geometry.packed_cameras import pack_camera_array
from inference.geometry.rig import Rig

SEED = 5


def mixed_rig(rng: np.random.Generator) -> Rig:
    """Pinhole with 4 and 5 coefficients (one with skew and tangential terms) and fisheye."""
    cameras = []
    for i, (fisheye, n_coefficients) in enumerate(
        [(False, 4), (False, 5), (True, 4), (False, 5), (True, 4)]
    ):
        f = rng.uniform(600, 1200)
        matrix = np.array([[f, rng.uniform(-2, 2), 640.0], [0.0, f * 1.01, 512.0], [0.0, 0.0, 1.0]])
        if fisheye:
            distortion = rng.uniform(-0.05, 0.05, 4)
        else:
            distortion = np.concatenate(
                [
                    rng.uniform(-0.3, 0.3, 2),
                    rng.uniform(-0.002, 0.002, 2),
                    rng.uniform(-0.05, 0.05, n_coefficients - 4),
                ]
            )
        cameras.append(
            Camera(
                f"v{i}", (1280, 1024), matrix, distortion, rng.normal(size=3), [0, 0, 3], fisheye
            )
        )
    return Rig(cameras)


def test_undistort_matches_each_camera() -> None:
    rng = np.random.default_rng(SEED)
    rig = mixed_rig(rng)
    pixels = rng.uniform([0, 0], [1280, 1024], size=(len(rig), 7, 13, 2))
    expected = np.stack([camera.undistort(p) for camera, p in zip(rig, pixels, strict=True)])
    x, y = undistort(pack_camera_array(rig), *np.moveaxis(pixels, (0, -1), (-1, 0)))
    got = np.moveaxis(np.stack([x, y]), (0, -1), (-1, 0))

    def round_trips(normalised: np.ndarray) -> np.ndarray:
        back = np.stack([c.distort(n) for c, n in zip(rig, normalised, strict=True)])
        return np.linalg.norm(back - pixels, axis=-1) < 1e-6

    # A few corners of the wide fisheye views map past 90 degrees, where the lens has no
    # inverse: there neither Newton iteration finds one. Everywhere else they agree.
    invertible = round_trips(expected)
    assert invertible.mean() > 0.99
    np.testing.assert_array_equal(round_trips(got), invertible)
    np.testing.assert_allclose(got[invertible], expected[invertible], atol=1e-12)


def test_pixel_jacobian_matches_finite_differences_of_distort() -> None:
    rng = np.random.default_rng(SEED)
    rig = mixed_rig(rng)
    normalised = rng.uniform(-0.6, 0.6, size=(len(rig), 50, 2))
    normalised[:, 0] = 0.0  # the optical axis, where the fisheye formula is a limit
    step = 1e-6
    numeric = np.empty((*normalised.shape, 2))
    for axis in range(2):
        delta = np.zeros(2)
        delta[axis] = step
        plus = np.stack([c.distort(p + delta) for c, p in zip(rig, normalised, strict=True)])
        minus = np.stack([c.distort(p - delta) for c, p in zip(rig, normalised, strict=True)])
        numeric[..., axis] = (plus - minus) / (2 * step)
    x, y = np.moveaxis(normalised, (0, -1), (-1, 0))  # (2, N, V)
    analytic = np.moveaxis(pixel_jacobian(pack_camera_array(rig), x, y), 1, 0)
    np.testing.assert_allclose(analytic, numeric, atol=1e-4)


def test_wrong_view_count_is_rejected() -> None:
    cameras = pack_camera_array(mixed_rig(np.random.default_rng(SEED)))
    message = "pixels must have the 5 views on their last axis, got shape (3, 4)"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        undistort(cameras, np.zeros((3, 4)), np.zeros((3, 4)))
    message = "normalised points must have the 5 views on their last axis, got shape (4,)"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        pixel_jacobian(cameras, np.zeros(4), np.zeros(4))
