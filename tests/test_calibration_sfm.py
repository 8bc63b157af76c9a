"""Structure from motion over a textured box rendered through the studio rig."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_helpers import small_rig

from inference.calibration import DisconnectedCamerasError
from inference.calibration.camera_graph import rotation_angle_deg
from inference.calibration.sfm import calibrate_from_features
from inference.calibration.studio_frame import transform_cameras
from inference.calibration.synthetic import render_box, textured_box

CORNER_A, CORNER_B = np.array([-0.5, -0.5, 1.2]), np.array([0.5, 0.5, 1.2])  # the marked points


def _marks(rig, point):
    out = {}
    for c in rig:
        uv = c.project(point)
        if 0 <= uv[0] < c.size[0] and 0 <= uv[1] < c.size[1]:
            out[c.name] = uv
    return out


@pytest.fixture(scope="module")
def scene():
    rig = small_rig(16, factor=0.5)  # 640x512 keeps the test quick; the benchmark runs full size
    rng = np.random.default_rng(0)
    box = textured_box(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.2]), rng)
    return rig, [render_box(c, box, rng=rng) for c in rig]


@pytest.mark.system  # ~15 s: 16 cameras, 120 pairs of SIFT matching
def test_sfm_recovers_the_rig_with_metric_scale(scene) -> None:
    rig, images = scene
    distance = float(np.linalg.norm(CORNER_A - CORNER_B))
    result = calibrate_from_features(
        list(rig),
        images,
        marks=(_marks(rig, CORNER_A), _marks(rig, CORNER_B), distance),
        max_features=1500,
    )
    root = next(
        i for i, c in enumerate(result.cameras) if np.allclose(c.rvec, 0) and np.allclose(c.tvec, 0)
    )
    truth = transform_cameras(list(rig), rig[root].rotation, rig[root].tvec)
    centre_mm = max(
        np.linalg.norm(a.center - b.center) * 1000
        for a, b in zip(result.cameras, truth, strict=True)
    )
    turn_deg = max(
        float(rotation_angle_deg(a.rotation @ b.rotation.T))
        for a, b in zip(result.cameras, truth, strict=True)
    )
    # Half-size images: about twice the full-size errors (the benchmark's figure).
    assert centre_mm < 10.0
    assert turn_deg < 0.25
    assert result.rms_px < 0.5
    assert np.all(result.camera_points > 100)


def test_sfm_names_cameras_that_cannot_be_placed(scene) -> None:
    rig, images = scene
    # Two neighbours that see the box, and a third whose image shows nothing.
    cameras, shown = list(rig)[:3], [images[0], images[1], np.full_like(images[2], 110)]
    with pytest.raises(
        DisconnectedCamerasError,
        match=r"^camera\(s\) 'cam_3' share too few matched object features",
    ):
        calibrate_from_features(cameras, shown, max_features=3000)


def test_sfm_refuses_images_of_the_wrong_size(scene) -> None:
    rig, images = scene
    with pytest.raises(ValueError, match=r"^camera 'cam_1': image is 320x256, expected 640x512$"):
        calibrate_from_features(list(rig), [images[0][::2, ::2], *images[1:]])
    with pytest.raises(ValueError, match=r"^got 2 images for 16 cameras$"):
        calibrate_from_features(list(rig), images[:2])
