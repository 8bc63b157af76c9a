"""Intrinsics: the real Pose2Sim photographs, synthetic pinhole and fisheye lenses, bad input."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np
import pytest
from calibration_helpers import scaled

from inference.calibration import View, calibrate_intrinsics, detect_views, parse_board
from inference.calibration.board import Detection
from inference.calibration.synthetic import intrinsic_views, project_board, render_board
from inference.geometry import studio_rig

REFERENCE = pathlib.Path(__file__).parent / "data" / "reference"
PHOTOS = REFERENCE / "pose2sim_intrinsics"
# The published calibration computed from these photographs (Pose2Sim's Calib_scene.toml).
PUBLISHED = {
    "cam01": {
        "fx": 1671.5012042021037,
        "fy": 1671.3866928599075,
        "cx": 564.6403499852015,
        "cy": 933.0074897877159,
    },
    "cam02": {
        "fx": 1675.7080607483433,
        "fy": 1675.4079150009259,
        "cx": 555.7798754387691,
        "cy": 937.7259328417255,
    },
}


def test_the_reference_photographs_are_in_the_repository() -> None:
    for cam in PUBLISHED:
        assert len(sorted((PHOTOS / cam).glob("*.jpg"))) == 7


@pytest.mark.parametrize("cam", sorted(PUBLISHED))
def test_real_photographs_reproduce_the_published_intrinsics(cam: str) -> None:
    board = parse_board("checkerboard:4x7:0.06")
    size, views = detect_views(cam, sorted((PHOTOS / cam).glob("*.jpg")), board)
    assert size == (1088, 1920)
    result = calibrate_intrinsics(cam, views, board, size)
    k, ref = result.camera.matrix, PUBLISHED[cam]
    assert abs(k[0, 0] / ref["fx"] - 1) < 0.01
    assert abs(k[1, 1] / ref["fy"] - 1) < 0.01
    assert np.hypot(k[0, 2] - ref["cx"], k[1, 2] - ref["cy"]) < 10.0
    assert result.rms_px < 0.5
    assert len(result.used) >= 6
    assert result.camera.distortion.size == 4


def _projected_views(camera, board, n, seed, noise_px=0.2) -> list[View]:
    rng = np.random.default_rng(seed)
    poses = intrinsic_views(camera, board, n, rng)
    return [
        View(f"v{i:02d}", project_board(camera, board, p, noise_px=noise_px, rng=rng))
        for i, p in enumerate(poses)
    ]


@pytest.mark.parametrize("fisheye", [False, True])
def test_synthetic_lens_within_half_a_percent(fisheye: bool) -> None:
    truth = studio_rig(2, fisheye=fisheye)[0]
    board = parse_board("checkerboard:9x6:0.05")
    result = calibrate_intrinsics(
        "cam_1", _projected_views(truth, board, 15, 4), board, truth.size, fisheye=fisheye
    )
    k, k_true = result.camera.matrix, truth.matrix
    assert np.all(np.abs(np.diag(k)[:2] / np.diag(k_true)[:2] - 1) < 0.005)
    assert np.all(np.abs(k[:2, 2] - k_true[:2, 2]) < 0.005 * k_true[0, 0])
    assert result.camera.fisheye is fisheye
    assert result.rms_px < 0.5


def test_rendered_fisheye_views_calibrate_through_the_detector() -> None:
    truth = scaled(studio_rig(2, fisheye=True)[0], 0.5)  # a 640x512 sensor keeps the test quick
    board = parse_board("charuco:7x10:0.06:0.045:DICT_5X5_100")
    rng = np.random.default_rng(5)
    poses = intrinsic_views(truth, board, 8, rng)
    views = [
        View(f"v{i}", board.detect(render_board(truth, board, p, rng=rng)))
        for i, p in enumerate(poses)
    ]
    result = calibrate_intrinsics("cam_1", views, board, truth.size, fisheye=True)
    assert np.all(np.abs(np.diag(result.camera.matrix)[:2] / np.diag(truth.matrix)[:2] - 1) < 0.01)
    assert result.rms_px < 0.5


def test_an_outlier_view_is_rejected_and_listed() -> None:
    truth = studio_rig(2)[0]
    board = parse_board("checkerboard:9x6:0.05")
    views = _projected_views(truth, board, 10, 6)
    bad = views[3].detection
    rng = np.random.default_rng(0)
    views[3] = View(
        views[3].name, Detection(bad.ids, bad.corners + rng.normal(0, 6.0, bad.corners.shape))
    )
    views.append(View("empty", None))
    result = calibrate_intrinsics("cam_1", views, board, truth.size)
    reasons = dict(result.rejected)
    assert reasons["empty"] == "board not found"
    assert reasons["v03"].startswith("outlier: rms ")
    assert "v03" not in result.used and len(result.used) == 9


def test_poor_coverage_and_tilt_are_warned() -> None:
    truth = studio_rig(2)[0]
    board = parse_board("checkerboard:9x6:0.05")
    rng = np.random.default_rng(7)
    views = []
    for i in range(6):  # a board held square-on in the middle of the image
        r = np.eye(3)
        t = np.array([-0.2, -0.125, 1.5]) + rng.normal(0, 0.01, 3)
        views.append(View(f"v{i}", project_board(truth, board, (r, t), noise_px=0.2, rng=rng)))
    result = calibrate_intrinsics("cam_1", views, board, truth.size)
    assert any("of the image (want 50%)" in w for w in result.warnings)
    assert any("board tilts span" in w for w in result.warnings)


def test_images_of_another_size_are_named(tmp_path: pathlib.Path) -> None:
    board = parse_board("checkerboard:4x7:0.06")
    photos = sorted((PHOTOS / "cam01").glob("*.jpg"))[:1]
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((1024, 1280), np.uint8))
    with pytest.raises(
        ValueError,
        match=rf"^{small}: image is 1280x1024, expected 1088x1920 like cam01_01_int.jpg \(every image of camera 'cam01' must be one size\)$",
    ):
        detect_views("cam01", [*photos, small], board)


def test_a_board_spec_that_matches_nothing_says_what_was_expected() -> None:
    board = parse_board("checkerboard:5x9:0.06")
    size, views = detect_views("cam01", sorted((PHOTOS / "cam01").glob("*.jpg"))[:2], board)
    with pytest.raises(
        ValueError,
        match=r"^camera 'cam01': board checkerboard:5x9:0.06 found in 0 of 2 images, expected at least 3 \(is the spec right\? checkerboard 5x9 counts inner corners\)$",
    ):
        calibrate_intrinsics("cam01", views, board, size)


def test_an_unreadable_image_is_named(tmp_path: pathlib.Path) -> None:
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    with pytest.raises(ValueError, match=rf"^{junk}: not a readable image file$"):
        detect_views("cam01", [junk], parse_board("checkerboard:4x7:0.06"))
