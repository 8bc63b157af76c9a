"""Extrinsics: camera graph, bundle adjustment, studio frame, the morning check."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_helpers import STUDIO_BOARD, floor_pose, projected_observations, small_rig

from inference.calibration import (
    DisconnectedCamerasError,
    ObservationSet,
    calibrate_extrinsics,
    check_calibration,
    parse_board,
)
from inference.calibration.camera_graph import average_rotations, rotation_angle_deg, spanning_tree
from inference.calibration.projection import pack_intrinsics, project_rows
from inference.calibration.studio_frame import (
    frame_from_floor_board,
    frame_from_points,
    transform_cameras,
    triangulate_marks,
)
from inference.calibration.synthetic import perturb_camera
from inference.geometry import Camera, rodrigues_to_matrix, studio_rig


def _errors(estimated, truth) -> tuple[float, float]:
    """(worst centre error mm, worst rotation error deg)."""
    centre = max(
        np.linalg.norm(a.center - b.center) * 1000 for a, b in zip(estimated, truth, strict=True)
    )
    turn = max(
        float(rotation_angle_deg(a.rotation @ b.rotation.T))
        for a, b in zip(estimated, truth, strict=True)
    )
    return centre, turn


def test_batched_projection_is_the_camera_model() -> None:
    rng = np.random.default_rng(0)
    for cam in (studio_rig(3)[1], studio_rig(3, fisheye=True)[2]):
        points = rng.uniform(-0.8, 0.8, (50, 3)) + np.array([0.0, 0.0, 1.2])
        n = points.shape[0]
        rows = project_rows(
            np.tile(cam.rvec, (n, 1)),
            np.tile(cam.tvec, (n, 1)),
            np.tile(pack_intrinsics(cam), (n, 1)),
            np.full(n, cam.fisheye),
            points,
        )
        expected = cam.project(points)
        ok = np.isfinite(expected).all(axis=1)
        assert ok.sum() > 20
        assert np.allclose(rows[ok], expected[ok], atol=1e-9)


def test_spanning_tree_takes_the_strongest_links() -> None:
    w = np.array([[0, 5, 1, 0], [5, 0, 9, 0], [1, 9, 0, 2], [0, 0, 2, 0]])
    assert spanning_tree(w, 0) == {1: 0, 2: 1, 3: 2}
    assert spanning_tree(np.array([[0, 0], [0, 0]]), 0) == {}


def test_rotation_average_ignores_nothing_it_should_not() -> None:
    r = rodrigues_to_matrix(np.array([0.1, -0.4, 0.2]))
    jitter = [
        rodrigues_to_matrix(np.array(v) * 1e-3) @ r
        for v in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0])
    ]
    assert float(rotation_angle_deg(average_rotations(np.array(jitter)) @ r.T)) < 1e-4


@pytest.mark.parametrize("fisheye", [False, True])
def test_board_views_give_the_rig_within_the_goals(fisheye: bool) -> None:
    rig = small_rig(8, fisheye=fisheye)
    observations, _ = projected_observations(list(rig), STUDIO_BOARD, 40, seed=1)
    result = calibrate_extrinsics(list(rig), parse_board(STUDIO_BOARD), observations)
    # The result's world is camera 0's frame: bring the truth there to compare.
    truth = transform_cameras(list(rig), rig[0].rotation, rig[0].tvec)
    centre_mm, turn_deg = _errors(result.cameras, truth)
    assert centre_mm < 5.0
    assert turn_deg < 0.1
    assert result.rms_px < 0.5
    assert np.all(result.camera_rms_px < 0.5)
    assert result.shared_views.shape == (8, 8)
    assert np.array_equal(np.diag(result.shared_views), result.camera_views)


def test_a_floor_board_sets_the_studio_frame() -> None:
    rig = small_rig(8)
    board = parse_board(STUDIO_BOARD)
    observations, poses = projected_observations(list(rig), STUDIO_BOARD, 30, seed=2)
    # One more view: the board lying on the floor at the studio origin.
    floor = floor_pose(STUDIO_BOARD)
    observations, _ = projected_observations(
        list(rig), STUDIO_BOARD, 0, seed=3, poses=[*poses, floor]
    )
    result = calibrate_extrinsics(list(rig), board, observations)
    rotation, translation = frame_from_floor_board(*result.board_pose(f"{len(poses):04d}"))
    studio = transform_cameras(result.cameras, rotation, translation)
    centre_mm, turn_deg = _errors(studio, list(rig))
    assert centre_mm < 5.0 and turn_deg < 0.1
    with pytest.raises(
        ValueError, match=r"^no board view named 'floor'; the views are '0000', '0001'"
    ):
        result.board_pose("floor")


def test_three_marked_points_set_the_studio_frame() -> None:
    rig = list(small_rig(6))
    frame_r = rodrigues_to_matrix(np.array([0.2, -0.1, 0.7]))
    frame_t = np.array([0.3, -0.2, 1.1])
    moved = transform_cameras(rig, frame_r, frame_t)  # the rig in some other frame
    marks = [np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.3, 0.8, 0.0])]
    seen = []
    for mark in marks:
        local = frame_r @ mark + frame_t
        pixels = {c.name: c.project(local) for c in moved}
        inside = {n: uv for n, uv in pixels.items() if 0 <= uv[0] < 1280 and 0 <= uv[1] < 1024}
        assert len(inside) >= 2
        seen.append(triangulate_marks(moved, inside))
    rotation, translation = frame_from_points(*seen)
    back = transform_cameras(moved, rotation, translation)
    centre_mm, turn_deg = _errors(back, rig)
    assert centre_mm < 1e-3 and turn_deg < 1e-4
    with pytest.raises(ValueError, match=r"^studio frame: the three points are in one line"):
        frame_from_points(marks[0], marks[1], np.array([2.0, 0.0, 0.0]))
    with pytest.raises(
        ValueError, match=r"^a marked point needs pixels in at least 2 cameras, got 1$"
    ):
        triangulate_marks(moved, {moved[0].name: np.array([1.0, 2.0])})


def test_a_camera_no_board_view_connects_is_named() -> None:
    rig = small_rig(6)
    observations, _ = projected_observations(list(rig), STUDIO_BOARD, 20, seed=4)
    alone = ObservationSet(
        observations.camera_names,
        observations.view_names,
        tuple(o for o in observations.observations if o.camera != 2),
    )
    with pytest.raises(
        DisconnectedCamerasError,
        match=r"^camera\(s\) 'cam_3' share no board view, directly or through other cameras, with 'cam_1'; 'cam_3' saw no board at all; expected every camera connected",
    ):
        calibrate_extrinsics(list(rig), parse_board(STUDIO_BOARD), alone)


@pytest.mark.parametrize("leave_one_out_below", [6, 0], ids=["leave-one-out", "boards-placed-once"])
def test_the_check_names_a_camera_moved_1cm_and_one_turned_half_a_degree(
    leave_one_out_below: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("inference.calibration.check.LEAVE_ONE_OUT_BELOW", leave_one_out_below)
    rig = list(small_rig(10))
    actual = list(rig)
    actual[3] = perturb_camera(actual[3], shift_m=np.array([0.0, 0.0, 0.01]), turn_rvec=np.zeros(3))
    actual[6] = perturb_camera(
        actual[6], shift_m=np.zeros(3), turn_rvec=np.radians(0.5) * np.array([1.0, 0.0, 0.0])
    )
    observations, _ = projected_observations(actual, STUDIO_BOARD, 40, seed=5)
    result = check_calibration(rig, parse_board(STUDIO_BOARD), observations)
    failed = {c.name: c for c in result.failed}
    assert set(failed) == {"cam_4", "cam_7"}
    assert 8.0 < failed["cam_4"].move_mm < 12.0
    assert 0.4 < failed["cam_7"].turn_deg < 0.6
    assert any(r.startswith("moved ") for r in failed["cam_4"].reasons)
    assert any(r.startswith("turned ") for r in failed["cam_7"].reasons)
    assert not result.passed
    clean, _ = projected_observations(rig, STUDIO_BOARD, 40, seed=6)
    again = check_calibration(rig, parse_board(STUDIO_BOARD), clean)
    assert again.passed, [c for c in again.cameras if c.reasons]
    assert max(c.move_mm for c in again.cameras) < 1.0


def test_intrinsics_must_match_the_observed_cameras() -> None:
    rig = small_rig(3)
    observations, _ = projected_observations(list(rig), STUDIO_BOARD, 5, seed=7)
    wrong = [
        Camera("other", c.size, c.matrix, c.distortion, c.rvec, c.tvec) if i == 0 else c
        for i, c in enumerate(rig)
    ]
    with pytest.raises(
        ValueError,
        match=r"^intrinsics are for cameras \['other', 'cam_2', 'cam_3'\], the observations for",
    ):
        calibrate_extrinsics(wrong, parse_board(STUDIO_BOARD), observations)


def test_refining_intrinsics_pulls_a_wrong_lens_back() -> None:
    rig = small_rig(6)
    observations, _ = projected_observations(list(rig), STUDIO_BOARD, 30, seed=8)
    off = []
    for c in rig:  # close-up intrinsics that are 0.5 % long and 2 px off centre
        k = c.matrix.copy()
        k[0, 0] *= 1.005
        k[1, 1] *= 1.005
        k[0, 2] += 2.0
        off.append(Camera(c.name, c.size, k, c.distortion, c.rvec, c.tvec, c.fisheye))
    fixed = calibrate_extrinsics(off, parse_board(STUDIO_BOARD), observations)
    refined = calibrate_extrinsics(off, parse_board(STUDIO_BOARD), observations, refine_intrinsics=True)
    focal = max(abs(a.matrix[0, 0] / b.matrix[0, 0] - 1) for a, b in zip(refined.cameras, rig, strict=True))
    assert focal < 0.002
    assert refined.rms_px < fixed.rms_px
    assert refined.rms_px < 0.5
