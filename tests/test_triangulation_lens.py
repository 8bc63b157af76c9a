"""The triangulators' own lens maths agree with ``Camera`` (both backends)."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from inference.geometry import Camera, Rig, studio_rig
from inference.geometry.lens_numba import undistort_row
from inference.geometry.lens_numpy import project, undistort
from inference.geometry.packed_cameras import COL_DIST, COL_FISHEYE
from inference.geometry.ransac_common import pack_cameras

SIZE = (1280, 1024)
MATRIX = np.array([[800.0, 0.5, 630.0], [0.0, 790.0, 520.0], [0.0, 0.0, 1.0]])


def _rigs() -> dict[str, Rig]:
    tangential = Camera.look_at(
        "tangential",
        np.array([0.0, -2.0, 1.0]),
        np.zeros(3),
        size=SIZE,
        matrix=MATRIX,
        distortion=np.array([-0.2, 0.08, 0.002, -0.001, -0.01]),
    )
    return {
        "radial": studio_rig(4),
        "fisheye": studio_rig(4, fisheye=True),
        "tangential": Rig([tangential]),
    }


@nb.njit
def _undistort_all(cols, cam, radial_only, u, v, out_x, out_y):  # (N, V) rows
    scratch = np.zeros((3, u.shape[1]))
    for i in range(u.shape[0]):
        undistort_row(cols, cam, radial_only, u[i], v[i], out_x[i], out_y[i], scratch)


@pytest.mark.parametrize("kind", ["radial", "fisheye", "tangential"])
def test_undistort_and_project_match_the_camera_model(kind: str) -> None:
    rig = _rigs()[kind]
    arrays = pack_cameras(rig, np.arange(len(rig)))
    rng = np.random.default_rng(40)
    pixels = rng.uniform((0.0, 0.0), SIZE, (500, len(rig), 2))  # (N, V, 2), every view
    pixels[::7, 0] = np.nan
    expected = rig.undistort(pixels, view_axis=1)
    u, v = np.ascontiguousarray(pixels[..., 0]), np.ascontiguousarray(pixels[..., 1])
    x, y = undistort(arrays.cameras, u, v)
    np.testing.assert_allclose(np.stack([x, y], -1), expected, atol=1e-12)
    cam = arrays.cameras
    radial_only = (
        (cam[:, COL_FISHEYE] == 0.0) & (cam[:, COL_DIST + 2] == 0.0) & (cam[:, COL_DIST + 3] == 0.0)
    )
    nx, ny = np.zeros_like(u), np.zeros_like(v)
    _undistort_all(arrays.columns, cam, radial_only, u, v, nx, ny)
    np.testing.assert_allclose(np.stack([nx, ny], -1), expected, atol=1e-12)
    # Back through project: the rays at depth 2 m land on the pixels again.
    rays = np.concatenate([expected, np.ones((*expected.shape[:-1], 1))], axis=-1) * 2.0
    world = np.einsum(
        "vji,nvj->nvi", np.stack([c.rotation for c in rig]), rays - np.stack([c.tvec for c in rig])
    )
    for view in range(len(rig)):
        again = project(cam, world[:, view])[:, view]
        np.testing.assert_allclose(again, pixels[:, view], atol=1e-7)
