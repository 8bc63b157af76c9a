"""``oms calibrate``: intrinsics from the real photographs, extrinsics and check from rendered views, bad input."""

from __future__ import annotations

import pathlib
import shutil

import cv2
import numpy as np
import pytest
from calibration_helpers import (
    floor_pose,
    small_rig,
    write_rig_file,
    write_view_folder,
)

from global_server.cli import main
from inference.calibration import parse_board
from inference.calibration.synthetic import perturb_camera, studio_board_poses
from inference.geometry import Camera
from inference.geometry.calibration_file import (
    load_calibration,
    load_calibration_with_metadata,
    save_calibration,
)

# Half-size cameras (640x512) need a bigger board than the studio's for their markers to
# stay detectable across the enclosure.
STUDIO_BOARD = "charuco:5x7:0.1:0.075:DICT_4X4_50"
PHOTOS = pathlib.Path(__file__).parent / "data" / "reference" / "pose2sim_intrinsics"


def _intrinsics_only(cameras) -> list[Camera]:
    return [
        Camera(c.name, c.size, c.matrix, c.distortion, np.zeros(3), np.zeros(3), c.fisheye)
        for c in cameras
    ]


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 6-camera half-size rig, its intrinsics file, a rig file and a folder of rendered views."""
    root = tmp_path_factory.mktemp("studio")
    rig = small_rig(6, factor=0.5)
    board = parse_board(STUDIO_BOARD)
    poses = studio_board_poses(rig, board, 22, np.random.default_rng(11), min_cameras=3)
    poses.append(floor_pose(STUDIO_BOARD))  # view 0022: the board on the floor
    write_view_folder(root / "views", list(rig), STUDIO_BOARD, poses, seed=12)
    save_calibration(_intrinsics_only(rig), root / "intrinsics.toml")
    write_rig_file(root / "rig.toml", rig.names, calibration="intrinsics.toml")
    return {"root": root, "rig": rig}


def test_intrinsics_command_writes_and_merges_cameras(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "cal.toml"
    spec = "checkerboard:7x4:0.06"  # either way round
    assert (
        main(
            [
                "calibrate",
                "intrinsics",
                "--board",
                spec,
                "--camera",
                "int_cam01_img",
                str(PHOTOS / "cam01"),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    images = [str(p) for p in sorted((PHOTOS / "cam02").glob("*.jpg"))]
    assert (
        main(
            [
                "calibrate",
                "intrinsics",
                "--board",
                spec,
                "--camera",
                "int_cam02_img",
                *images,
                "-o",
                str(out),
            ]
        )
        == 0
    )
    cameras, metadata = load_calibration_with_metadata(out)
    assert [c.name for c in cameras] == ["int_cam01_img", "int_cam02_img"]
    assert abs(cameras[0].matrix[0, 0] / 1671.5012042021037 - 1) < 0.01
    assert set(metadata) == {"intrinsics_rms_px_int_cam01_img", "intrinsics_rms_px_int_cam02_img"}
    printed = capsys.readouterr().out
    assert "PASS: rms " in printed and "rejected cam02_06_int.jpg: board not found" in printed


def test_extrinsics_then_check_on_rendered_views(
    studio: dict, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    root, rig = studio["root"], studio["rig"]
    out, picture = tmp_path / "cal.toml", tmp_path / "rig.png"
    argv = [
        "calibrate",
        "extrinsics",
        "--rig",
        str(root / "rig.toml"),
        "--board",
        STUDIO_BOARD,
        "--views",
        str(root / "views"),
        "-o",
        str(out),
        "--floor-view",
        "0022",
        "--report-png",
        str(picture),
        "-q",
    ]
    code = main(argv)
    assert code == 0, capsys.readouterr().out
    printed = capsys.readouterr().out
    assert "overall: PASS" in printed and "frame: studio: the floor board of view '0022'" in printed
    cameras, metadata = load_calibration_with_metadata(out)
    assert metadata["board"] == STUDIO_BOARD
    # The floor board is seen by one 640x512 camera here, so the frame is good to ~1 degree;
    # the rig's own shape (centres after the best rigid fit) is good to a few mm.
    got = np.stack([c.center for c in cameras])
    true = rig.centers
    assert np.max(np.linalg.norm(got - true, axis=1)) < 0.05
    u, _, vt = np.linalg.svd((got - got.mean(0)).T @ (true - true.mean(0)))
    fitted = (got - got.mean(0)) @ (u @ vt) + true.mean(0)
    assert np.max(np.linalg.norm(fitted - true, axis=1)) < 0.01
    image = cv2.imread(str(picture))
    assert image is not None and image.shape[1] == 2 * image.shape[0]

    assert main(["calibrate", "check", str(out), "--views", str(root / "views"), "-q"]) == 0
    assert "PASS: all 6 cameras" in capsys.readouterr().out

    bumped = tmp_path / "bumped.toml"
    # Six 640x512 cameras with a handful of views each place boards to a few mm: the
    # thresholds here suit that scene (the 1 cm / 0.5 degree figure is the benchmark's).
    moved = [
        perturb_camera(c, shift_m=np.zeros(3), turn_rvec=np.radians([0.0, 2.0, 0.0]))
        if c.name == "cam_3"
        else c
        for c in cameras
    ]
    save_calibration(moved, bumped, metadata)
    loose = ["--max-move-mm", "20", "--max-turn-deg", "0.8", "--max-rms-px", "3"]
    assert (
        main(["calibrate", "check", str(bumped), "--views", str(root / "views"), "-q", *loose]) == 1
    )
    printed = capsys.readouterr().out
    row = next(line for line in printed.splitlines() if line.startswith("cam_3 "))
    assert "FAIL (" in row and ("turned 1.9" in row or "turned 2.0" in row)
    assert "moved or fit badly: " in printed and "cam_3" in printed.splitlines()[-1]
    # Cameras that only cam_3 could vouch for are failed as unverifiable, never passed.
    for line in printed.splitlines()[1:-1]:
        assert "PASS" in line or "FAIL (" in line


def _error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_bad_board_spec_is_one_line_exit_2(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    assert (
        main(
            [
                "calibrate",
                "intrinsics",
                "--board",
                "checkerboard:4x7",
                "--camera",
                "c",
                str(PHOTOS / "cam01"),
                "-o",
                str(tmp_path / "x.toml"),
            ]
        )
        == 2
    )
    assert _error_line(capsys).startswith(
        "oms calibrate: error: board spec 'checkerboard:4x7': checkerboard takes 3 fields, got 2"
    )


def test_extrinsics_bad_inputs(
    studio: dict, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    root = studio["root"]
    base = [
        "calibrate",
        "extrinsics",
        "--rig",
        str(root / "rig.toml"),
        "--board",
        STUDIO_BOARD,
        "-o",
        str(tmp_path / "o.toml"),
        "-q",
    ]

    assert (
        main(
            [
                *base[:4],
                "--board",
                "checkerboard:4x7:0.06",
                *base[6:],
                "--views",
                str(root / "views"),
            ]
        )
        == 2
    )
    assert "extrinsics need a ChArUco board (got checkerboard:4x7:0.06)" in _error_line(capsys)

    views = tmp_path / "views"
    shutil.copytree(root / "views", views)
    (views / "cam_9").mkdir()
    assert main([*base, "--views", str(views)]) == 2
    assert _error_line(capsys).endswith(
        "folder(s) 'cam_9' name no camera of the calibration (expected one folder per camera: 'cam_1', 'cam_2', 'cam_3', 'cam_4', 'cam_5', 'cam_6')"
    )
    (views / "cam_9").rmdir()

    odd = sorted((views / "cam_2").iterdir())[0]
    cv2.imwrite(str(odd), np.zeros((480, 640), np.uint8))
    assert main([*base, "--views", str(views)]) == 2
    assert (
        _error_line(capsys)
        == f"oms calibrate: error: {odd}: image is 640x480, expected 640x512 (the calibrated size of camera 'cam_2')"
    )
    odd.unlink()

    shutil.rmtree(views / "cam_4")
    assert main([*base, "--views", str(views)]) == 2
    assert (
        "camera(s) 'cam_4' share no board view, directly or through other cameras, with 'cam_1'; 'cam_4' saw no board at all"
        in _error_line(capsys)
    )

    lonely = write_rig_file(tmp_path / "lonely.toml", ["cam_1", "cam_2"])
    assert (
        main(
            [
                "calibrate",
                "extrinsics",
                "--rig",
                str(lonely),
                "--board",
                STUDIO_BOARD,
                "--views",
                str(views),
                "-o",
                str(tmp_path / "o.toml"),
            ]
        )
        == 2
    )
    assert (
        _error_line(capsys)
        == f"oms calibrate: error: {lonely}: has no 'calibration' key; give the intrinsics with --intrinsics CAL.toml"
    )

    partial = tmp_path / "partial.toml"
    save_calibration(list(load_calibration(root / "intrinsics.toml"))[:2], partial)
    assert main([*base, "--views", str(views), "--intrinsics", str(partial)]) == 2
    assert "no intrinsics for camera(s) 'cam_3', 'cam_4', 'cam_5', 'cam_6'" in _error_line(capsys)


def test_check_needs_a_board(
    studio: dict, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture
) -> None:
    cal = tmp_path / "cal.toml"
    save_calibration(list(studio["rig"]), cal)
    assert main(["calibrate", "check", str(cal), "--views", str(studio["root"] / "views")]) == 2
    assert (
        _error_line(capsys)
        == f"oms calibrate: error: {cal}: names no board in [metadata]; give it with --board SPEC"
    )


def test_sfm_bad_inputs(studio: dict, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture) -> None:
    root = studio["root"]
    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "cam_1.png"), np.zeros((512, 640), np.uint8))
    marks = tmp_path / "marks.toml"
    marks.write_text('distance_m = 1.0\n[a]\ncam_1 = [1, 2]\ncam_2 = [3, 4]\n[b]\ncam_1 = [5, 6]\ncam_2 = [7, 8]\n')
    base = ["calibrate", "sfm", "--rig", str(root / "rig.toml"), "--images", str(images), "-o", str(tmp_path / "o.toml")]
    assert main([*base, "--marks", str(marks)]) == 2
    assert _error_line(capsys) == f"oms calibrate: error: {images}: no image for camera(s) 'cam_2', 'cam_3', 'cam_4', 'cam_5', 'cam_6' (expected {images}/<camera>.png)"
    marks.write_text('distance_m = -1\n[a]\n[b]\n')
    assert main([*base, "--marks", str(marks)]) == 2
    assert _error_line(capsys) == f"oms calibrate: error: {marks}: key 'distance_m' must be a number of metres > 0, got -1"
    marks.write_text('distance_m = 1.0\n[a]\ncam_1 = "here"\n[b]\n')
    assert main([*base, "--marks", str(marks)]) == 2
    assert _error_line(capsys) == f"oms calibrate: error: {marks}: [a] cam_1 must be [u, v] pixels, got 'here'"
