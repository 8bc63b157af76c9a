"""``oms calibrate``: calibrate the rig's cameras and check a calibration before a session.

    oms calibrate intrinsics --board SPEC --camera NAME IMAGES... -o CAL.toml [--fisheye]
    oms calibrate extrinsics --rig RIG.toml --board SPEC --views DIR -o CAL.toml
    oms calibrate check CAL.toml --views DIR [--board SPEC]
    oms calibrate sfm --rig RIG.toml --images DIR --marks MARKS.toml -o CAL.toml

``intrinsics`` adds (or replaces) one camera's table in CAL.toml, keeping the others, so
running it once per camera builds the rig's intrinsics file. ``extrinsics`` starts from
those intrinsics (``--intrinsics``, else the rig file's ``calibration``). Exit status: 0
when every camera passes the operator's thresholds, 1 when one fails (the file is still
written, and the report names it), 2 for bad input. See docs/calibration.md.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import pathlib
import sys
from collections.abc import Callable

import cv2

from global_server.cli.calibration_inputs import (
    MARK_TABLES,
    axis_marks,
    distance_marks,
    existing_calibration,
    expand_images,
    rig_intrinsics,
)
from global_server.cli.errors import CommandError, operator_input
from global_server.cli.progress import add_quiet_option
from inference.calibration.board import SPEC_FORMS
from inference.calibration.check import CheckThresholds
from inference.geometry import Camera
from inference.geometry.calibration_file import load_calibration_with_metadata, save_calibration

DEFAULT_MAX_RMS_PX = 1.0
EXIT_FAIL = 1


def _on_operator_input(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """The calibration layer checks the operator's images, boards, views and marks and says
    what is wrong with them in a ValueError (a board spec that matches nothing, images of
    another size, a camera no view connects): one line, exit 2, not a bug report."""

    @functools.wraps(run)
    def checked(args: argparse.Namespace) -> int:
        with operator_input():
            return run(args)

    return checked


def _board_argument(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument(
        "--board", metavar="SPEC", required=required, help=f"the board: {SPEC_FORMS}"
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="calibrate the cameras (intrinsics, extrinsics) and check a calibration",
        description="Calibrate the rig's cameras from board views and check a calibration.",
    )
    actions = parser.add_subparsers(dest="calibrate_command", metavar="ACTION")
    actions.required = True

    intr = actions.add_parser(
        "intrinsics",
        help="one camera's lens from images (or videos) of a board",
        description="Fit one camera's intrinsics from board images or videos and add them to CAL.toml "
        "(other cameras in the file are kept).",
    )
    _board_argument(intr)
    intr.add_argument(
        "--camera", required=True, metavar="NAME", help="the camera's name in the calibration"
    )
    intr.add_argument(
        "images",
        nargs="+",
        type=pathlib.Path,
        metavar="IMAGES",
        help="image or video files, or folders of images",
    )
    intr.add_argument("-o", "--output", required=True, type=pathlib.Path, metavar="CAL.toml")
    intr.add_argument(
        "--fisheye", action="store_true", help="fit the fisheye model (k1..k4) instead of pinhole"
    )
    intr.add_argument("--k3", action="store_true", help="pinhole: fit k3 too (default k1 k2 p1 p2)")
    intr.add_argument(
        "--video-step",
        type=int,
        default=10,
        metavar="N",
        help="use every N-th video frame (default 10)",
    )
    intr.add_argument(
        "--max-rms-px",
        type=float,
        default=DEFAULT_MAX_RMS_PX,
        metavar="X",
        help=f"FAIL above this RMS (default {DEFAULT_MAX_RMS_PX:g} px)",
    )
    intr.set_defaults(func=_on_operator_input(run_intrinsics))

    ext = actions.add_parser(
        "extrinsics",
        help="every camera's pose from board views seen by several cameras",
        description="Bundle-adjust every camera's pose from board views (one folder per camera, "
        "same file stem = same instant) and write the rig's calibration.",
    )
    ext.add_argument(
        "--rig",
        required=True,
        type=pathlib.Path,
        metavar="RIG.toml",
        help="the rig file (camera names)",
    )
    _board_argument(ext)
    ext.add_argument(
        "--views", required=True, type=pathlib.Path, metavar="DIR", help="DIR/<camera>/<view>.png"
    )
    ext.add_argument("-o", "--output", required=True, type=pathlib.Path, metavar="CAL.toml")
    ext.add_argument(
        "--intrinsics",
        type=pathlib.Path,
        metavar="CAL.toml",
        help="per-camera intrinsics (default: the rig file's calibration)",
    )
    frame = ext.add_mutually_exclusive_group()
    frame.add_argument(
        "--floor-view",
        metavar="VIEW",
        help="the view (file stem) where the board lies on the floor: it sets the studio frame",
    )
    frame.add_argument(
        "--points",
        type=pathlib.Path,
        metavar="MARKS.toml",
        help="three marked floor points ([origin], [x_axis], [xy_plane] tables of camera = [u, v])",
    )
    ext.add_argument(
        "--refine-intrinsics",
        action="store_true",
        help="refine focal length, principal point and distortion too",
    )
    ext.add_argument(
        "--max-rms-px",
        type=float,
        default=DEFAULT_MAX_RMS_PX,
        metavar="X",
        help=f"FAIL a camera above this RMS (default {DEFAULT_MAX_RMS_PX:g} px)",
    )
    ext.add_argument(
        "--report-png",
        type=pathlib.Path,
        metavar="PNG",
        help="draw the rig from above and from the side",
    )
    add_quiet_option(ext)
    ext.set_defaults(func=_on_operator_input(run_extrinsics))

    sfm = actions.add_parser(
        "sfm",
        help="every camera's pose from one image each of a large textured object (the paper's way)",
        description="Structure from motion: SIFT features of a textured static object matched across "
        "cameras, every pose and object point bundle-adjusted, the scale from one known distance.",
    )
    sfm.add_argument(
        "--rig",
        required=True,
        type=pathlib.Path,
        metavar="RIG.toml",
        help="the rig file (camera names)",
    )
    sfm.add_argument(
        "--images",
        required=True,
        type=pathlib.Path,
        metavar="DIR",
        help="DIR/<camera>.png: one image per camera",
    )
    sfm.add_argument(
        "--marks",
        required=True,
        type=pathlib.Path,
        metavar="MARKS.toml",
        help="distance_m = D, and [a], [b] tables of camera = [u, v] pixels of two marked points D metres apart",
    )
    sfm.add_argument("-o", "--output", required=True, type=pathlib.Path, metavar="CAL.toml")
    sfm.add_argument(
        "--intrinsics",
        type=pathlib.Path,
        metavar="CAL.toml",
        help="per-camera intrinsics (default: the rig file's calibration)",
    )
    sfm.add_argument(
        "--refine-intrinsics",
        action="store_true",
        help="refine focal length, principal point and distortion too",
    )
    sfm.add_argument(
        "--max-rms-px",
        type=float,
        default=DEFAULT_MAX_RMS_PX,
        metavar="X",
        help=f"FAIL a camera above this RMS (default {DEFAULT_MAX_RMS_PX:g} px)",
    )
    sfm.add_argument(
        "--report-png",
        type=pathlib.Path,
        metavar="PNG",
        help="draw the rig from above and from the side",
    )
    sfm.set_defaults(func=_on_operator_input(run_sfm))

    chk = actions.add_parser(
        "check",
        help="re-test a calibration on fresh board views; name bumped cameras",
        description="Re-test CAL.toml on fresh board views and name every camera that moved. "
        "Exit status 0 when all pass, 1 when a camera fails, 2 for bad input.",
    )
    chk.add_argument("calibration", type=pathlib.Path, metavar="CAL.toml")
    chk.add_argument(
        "--views", required=True, type=pathlib.Path, metavar="DIR", help="DIR/<camera>/<view>.png"
    )
    _board_argument(chk, required=False)
    defaults = CheckThresholds()
    for field in ("max_move_mm", "max_turn_deg", "max_rms_px"):
        default = getattr(defaults, field)
        chk.add_argument(
            "--" + field.replace("_", "-"),
            type=float,
            default=default,
            metavar="X",
            help=f"default {default:g}",
        )
    chk.add_argument(
        "--report-png", type=pathlib.Path, metavar="PNG", help="draw the rig, failed cameras in red"
    )
    add_quiet_option(chk)
    chk.set_defaults(func=_on_operator_input(run_check))


# -- intrinsics ------------------------------------------------------------------------------


def run_intrinsics(args: argparse.Namespace) -> int:
    from inference.calibration import calibrate_intrinsics, detect_views, parse_board
    board = parse_board(args.board)
    paths = expand_images(args.images)
    size, views = detect_views(args.camera, paths, board, video_step=args.video_step)
    result = calibrate_intrinsics(args.camera, views, board, size, fisheye=args.fisheye, k3=args.k3)
    cameras, metadata = existing_calibration(args.output)
    replaced = (
        [c.name for c in cameras].index(args.camera)
        if args.camera in [c.name for c in cameras]
        else None
    )
    if replaced is None:
        cameras.append(result.camera)
    else:
        old = cameras[replaced]
        # Keep a pose the file already had: only the lens is recalibrated here.
        cameras[replaced] = Camera(
            old.name,
            result.camera.size,
            result.camera.matrix,
            result.camera.distortion,
            old.rvec,
            old.tvec,
            result.camera.fisheye,
        )
    metadata = dict(metadata)
    metadata[f"intrinsics_rms_px_{args.camera}"] = round(result.rms_px, 4)
    save_calibration(cameras, args.output, metadata)
    print(result.summary())
    for name, reason in result.rejected:
        print(f"  rejected {name}: {reason}")
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    passed = result.rms_px <= args.max_rms_px
    print(
        f"{'PASS' if passed else 'FAIL'}: rms {result.rms_px:.3f} px (threshold {args.max_rms_px:g} px); wrote {args.output}"
    )
    return 0 if passed else EXIT_FAIL


# -- extrinsics ------------------------------------------------------------------------------


def run_extrinsics(args: argparse.Namespace) -> int:
    from inference.calibration import BoardKind, calibrate_extrinsics, load_view_folder, parse_board
    from inference.calibration.report import format_rig_report, rig_report_rows, save_rig_picture
    from inference.calibration.studio_frame import (
        frame_from_floor_board,
        frame_from_points,
        transform_cameras,
        triangulate_marks,
    )
    board = parse_board(args.board)
    if board.kind is not BoardKind.CHARUCO:
        raise CommandError(
            f"extrinsics need a ChArUco board (got {board.spec}): a checkerboard's corner order "
            "flips between cameras that see it from opposite sides"
        )
    cameras = rig_intrinsics(args.rig, args.intrinsics)
    observations = load_view_folder(args.views, cameras, board, progress=not args.quiet)
    result = calibrate_extrinsics(
        cameras, board, observations, refine_intrinsics=args.refine_intrinsics
    )
    calibrated = list(result.cameras)
    frame = f"camera {calibrated[0].name!r} (no floor board or marks given)"
    if args.floor_view is not None:
        rotation, translation = frame_from_floor_board(*result.board_pose(args.floor_view))
        calibrated = transform_cameras(calibrated, rotation, translation)
        frame = f"studio: the floor board of view {args.floor_view!r}"
    elif args.points is not None:
        marks = axis_marks(args.points)
        points = [triangulate_marks(calibrated, marks[t]) for t in MARK_TABLES]
        rotation, translation = frame_from_points(*points)
        calibrated = transform_cameras(calibrated, rotation, translation)
        frame = f"studio: the marks of {args.points.name}"
    rows = rig_report_rows(
        list(observations.camera_names),
        result.camera_views,
        result.camera_rms_px,
        result.shared_views,
        max_rms_px=args.max_rms_px,
    )
    print(format_rig_report(rows, result.shared_views, observations.camera_names))
    print(
        f"bundle adjustment: {len(observations.view_names)} views, rms {result.rms_px:.3f} px, {result.iterations} evaluations, {result.seconds:.1f} s; frame: {frame}"
    )
    for cam, view, reason in result.dropped:
        print(f"  dropped {cam} view {view}: {reason}")
    metadata = {
        "error": round(result.rms_px, 4),
        "board": board.spec,
        "frame": frame,
        "views": len(observations.view_names),
        "calibrated": datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat(),
    }
    save_calibration(calibrated, args.output, metadata)
    failed = [r.name for r in rows if not r.passed]
    if args.report_png is not None:
        save_rig_picture(args.report_png, calibrated, failed)
    print(f"wrote {args.output}")
    return EXIT_FAIL if failed else 0


# -- structure from motion --------------------------------------------------------------------


def run_sfm(args: argparse.Namespace) -> int:
    from inference.calibration.report import format_rig_report, rig_report_rows, save_rig_picture
    from inference.calibration.sfm import calibrate_from_features
    from inference.calibration.views import image_files

    cameras = rig_intrinsics(args.rig, args.intrinsics)
    marks = distance_marks(args.marks)
    if not args.images.is_dir():
        raise CommandError(f"{args.images}: no such folder of images")
    by_stem = {p.stem: p for p in image_files(args.images)}
    missing = [c.name for c in cameras if c.name not in by_stem]
    if missing:
        raise CommandError(
            f"{args.images}: no image for camera(s) {', '.join(map(repr, missing))} (expected {args.images}/<camera>.png)"
        )
    images = []
    for c in cameras:
        image = cv2.imread(str(by_stem[c.name]), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CommandError(f"{by_stem[c.name]}: not a readable image file")
        images.append(image)
    result = calibrate_from_features(
        cameras, images, marks=marks, refine_intrinsics=args.refine_intrinsics
    )
    names = [c.name for c in cameras]
    rows = rig_report_rows(
        names,
        result.camera_points,
        result.camera_rms_px,
        result.pair_inliers,
        max_rms_px=args.max_rms_px,
        min_shared=1,
    )
    print(
        format_rig_report(rows, result.pair_inliers, names).replace("board view", "matched feature")
    )
    print(
        f"structure from motion: {len(result.points)} object points, rms {result.rms_px:.3f} px, scale x{result.scale:.4g}, {result.seconds:.1f} s"
    )
    metadata = {
        "error": round(result.rms_px, 4),
        "method": "structure from motion",
        "frame": f"camera {result.cameras[0].name!r} frame axes, metric from {args.marks.name}",
        "calibrated": datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat(),
    }
    save_calibration(result.cameras, args.output, metadata)
    failed = [r.name for r in rows if not r.passed]
    if args.report_png is not None:
        save_rig_picture(args.report_png, result.cameras, failed)
    print(f"wrote {args.output}")
    return EXIT_FAIL if failed else 0


# -- check -----------------------------------------------------------------------------------


def run_check(args: argparse.Namespace) -> int:
    from inference.calibration import Verdict, check_calibration, load_view_folder, parse_board
    from inference.calibration.report import save_rig_picture
    cameras, metadata = load_calibration_with_metadata(args.calibration)
    spec = args.board or metadata.get("board")
    if not spec:
        raise CommandError(
            f"{args.calibration}: names no board in [metadata]; give it with --board SPEC"
        )
    board = parse_board(str(spec))
    thresholds = CheckThresholds(args.max_rms_px, args.max_move_mm, args.max_turn_deg)
    observations = load_view_folder(args.views, cameras, board, progress=not args.quiet)
    result = check_calibration(cameras, board, observations, thresholds)
    width = max(6, *(len(c.name) for c in result.cameras))
    print(f"{'camera':<{width}}  views  rms_px  move_mm  turn_deg  verdict")
    for c in result.cameras:
        verdict = c.verdict.value + (f" ({'; '.join(c.reasons)})" if c.reasons else "")
        print(
            f"{c.name:<{width}}  {c.views:5d}  {c.rms_px:6.3f}  {c.move_mm:7.2f}  {c.turn_deg:8.3f}  {verdict}"
        )
    failed = [c.name for c in result.cameras if c.verdict is Verdict.FAIL]
    if args.report_png is not None:
        save_rig_picture(args.report_png, cameras, failed)
    if failed:
        print(
            f"FAIL: {len(failed)} camera(s) moved or fit badly: {', '.join(failed)}; recalibrate them"
        )
        return EXIT_FAIL
    print(
        f"PASS: all {len(result.cameras)} cameras within {thresholds.max_move_mm:g} mm, {thresholds.max_turn_deg:g} deg, {thresholds.max_rms_px:g} px"
    )
    return 0
