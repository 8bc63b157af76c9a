"""The camera model agrees with OpenCV's projection and inverts its own distortion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from inference.geometry import Camera, matrix_to_rodrigues, rodrigues_to_matrix

RNG_SEED = 7


def random_camera(rng: np.random.Generator, fisheye: bool, n_dist: int = 5) -> Camera:
    f = rng.uniform(600, 1800)
    k = np.array(
        [
            [f, 0.0, rng.uniform(500, 700)],
            [0.0, f * rng.uniform(0.98, 1.02), rng.uniform(400, 600)],
            [0, 0, 1],
        ]
    )
    if fisheye:
        dist = rng.uniform(-0.05, 0.05, 4)
    else:
        dist = np.concatenate(
            [
                rng.uniform(-0.3, 0.3, 2),
                rng.uniform(-0.002, 0.002, 2),
                rng.uniform(-0.05, 0.05, n_dist - 4),
            ]
        )
    return Camera(
        "cam",
        (1280, 1024),
        k,
        dist,
        rng.normal(size=3),
        rng.normal(size=3) * 0.3 + [0, 0, 3],
        fisheye,
    )


def points_in_view(cam: Camera, rng: np.random.Generator, n: int) -> np.ndarray:
    # Points in front of the camera within roughly +-35 degrees of the axis.
    cam_pts = np.column_stack([rng.uniform(-0.7, 0.7, (n, 2)), np.ones(n)]) * rng.uniform(
        0.5, 5.0, (n, 1)
    )
    return (cam_pts - cam.tvec) @ cam.rotation


@pytest.mark.parametrize("n_dist", [4, 5])
def test_pinhole_projection_matches_opencv(n_dist: int) -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(10):
        cam = random_camera(rng, fisheye=False, n_dist=n_dist)
        pts = points_in_view(cam, rng, 500)
        ours = cam.project(pts)
        ref, _ = cv2.projectPoints(pts, cam.rvec, cam.tvec, cam.matrix, cam.distortion)
        np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6, rtol=0)


def test_fisheye_projection_matches_opencv() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(10):
        cam = random_camera(rng, fisheye=True)
        pts = points_in_view(cam, rng, 500)
        ours = cam.project(pts)
        ref, _ = cv2.fisheye.projectPoints(
            pts[None], cam.rvec, cam.tvec, cam.matrix, cam.distortion
        )
        np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6, rtol=0)


@pytest.mark.parametrize("fisheye", [False, True])
def test_undistort_inverts_distort(fisheye: bool) -> None:
    rng = np.random.default_rng(RNG_SEED)
    cam = random_camera(rng, fisheye=fisheye)
    normalised = rng.uniform(-0.7, 0.7, (3, 400, 2))
    back = cam.undistort(cam.distort(normalised))
    np.testing.assert_allclose(back, normalised, atol=1e-10)
    assert back.shape == (3, 400, 2)


def test_undistort_matches_opencv() -> None:
    rng = np.random.default_rng(RNG_SEED)
    cam = random_camera(rng, fisheye=False)
    px = rng.uniform([100, 100], [1180, 924], (300, 2))
    ref = cv2.undistortPoints(
        px[:, None],
        cam.matrix,
        cam.distortion,
        None,
        None,
        None,
        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14),
    ).reshape(-1, 2)
    np.testing.assert_allclose(cam.undistort(px), ref, atol=1e-8)


def test_points_behind_camera_project_to_nan_and_nan_propagates() -> None:
    cam = Camera(
        "c", (100, 100), np.diag([100.0, 100.0, 1.0]), np.zeros(4), np.zeros(3), np.zeros(3)
    )
    out = cam.project(np.array([[0.0, 0.0, -1.0], [np.nan, 0.0, 1.0], [0.1, 0.0, 1.0]]))
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2], [10.0, 0.0])


def test_rodrigues_round_trip_matches_opencv() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for rvec in [*rng.normal(size=(20, 3)), np.array([np.pi, 0, 0]), np.zeros(3)]:
        r = rodrigues_to_matrix(rvec)
        np.testing.assert_allclose(r, cv2.Rodrigues(rvec)[0], atol=1e-12)
        np.testing.assert_allclose(rodrigues_to_matrix(matrix_to_rodrigues(r)), r, atol=1e-9)


def test_look_at_points_the_axis_at_the_target() -> None:
    k = np.array([[787.0, 0, 640], [0, 787.0, 512], [0, 0, 1]])
    cam = Camera.look_at(
        "c", [2.0, 0.0, 1.0], [0.0, 0.0, 1.0], size=(1280, 1024), matrix=k, distortion=np.zeros(4)
    )
    np.testing.assert_allclose(cam.project(np.array([0.0, 0.0, 1.0])), [640, 512], atol=1e-9)
    # world up is image up (smaller v)
    assert cam.project(np.array([0.0, 0.0, 1.5]))[1] < 512
    np.testing.assert_allclose(cam.center, [2.0, 0.0, 1.0], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"matrix": np.eye(2)},
            "^camera 'c': matrix must be a finite 3x3 array, got shape \\(2, 2\\)$",
        ),
        (
            {"distortion": np.zeros(3)},
            "^camera 'c': pinhole distortion takes 4 or 5 finite coefficients, got 3$",
        ),
        (
            {"distortion": np.zeros(5), "fisheye": True},
            "^camera 'c': fisheye distortion takes 4 finite coefficients, got 5$",
        ),
        (
            {"tvec": [0, 0]},
            "^camera 'c': translation must be 3 finite numbers, got shape \\(2,\\)$",
        ),
        ({"size": (0, 10)}, "^camera 'c': size must be \\[width, height\\] > 0, got \\(0, 10\\)$"),
    ],
)
def test_bad_camera_parameters_are_named(kwargs: dict, message: str) -> None:
    args = {
        "name": "c",
        "size": (10, 10),
        "matrix": np.eye(3),
        "distortion": np.zeros(4),
        "rvec": np.zeros(3),
        "tvec": np.zeros(3),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        Camera(**args)
