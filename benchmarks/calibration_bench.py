"""Calibration figures of the calibration issue (fixed seeds).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/calibration_bench.py [--cameras 8 16 32 62]
        [--baseline-cameras 8 16 32] [--skip real noise rig fisheye rendered check sfm]

1. Real photographs (Pose2Sim's checkerboard images): focal length and principal point
   against the published calibration (the baseline), goal 1 % and 10 px.
2. The detector's own corner noise on boards rendered through the studio's lens models
   (pinhole and fisheye), which the next figures add as detection noise.
3. The studio rig (pinhole and fisheye): per-camera intrinsics from close-up board views,
   then extrinsics by bundle adjustment from ~100 shared board views a camera; intrinsics
   error, camera-centre and rotation error, RMS. Goals: 0.5 %, 5 mm, 0.1 deg, 0.5 px.
   Timed (wall and CPU) for 8, 16, 32 and 62 cameras with the reduced camera system, and
   with the previous solver (SciPy least_squares, the baseline) on the same views where it
   is affordable (8, 16, 32); the growth exponent of each is fitted (near linear is the goal).
4. Rendered boards through the detector, 8 cameras: the whole pipeline on images.
5. The morning check on 62 cameras: one camera moved 1 cm, one turned 0.5 deg.
6. Structure from motion over a textured box (the paper's way), full-size images, with the
   features weighted by keypoint size and (the baseline) alike.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from calibration_helpers import STUDIO_BOARD, write_view_folder  # noqa: E402

from inference.calibration import (  # noqa: E402
    ObservationSet,
    View,
    calibrate_extrinsics,
    calibrate_intrinsics,
    check_calibration,
    detect_views,
    load_view_folder,
    parse_board,
)
from inference.calibration.camera_graph import rotation_angle_deg  # noqa: E402
from inference.calibration.sfm import calibrate_from_features  # noqa: E402
from inference.calibration.studio_frame import transform_cameras  # noqa: E402
from inference.calibration.synthetic import (  # noqa: E402
    camera_from_world,
    intrinsic_views,
    perturb_camera,
    project_board,
    render_board,
    render_box,
    studio_board_poses,
    textured_box,
)
from inference.geometry import studio_rig  # noqa: E402

PHOTOS = REPO / "tests" / "data" / "reference" / "pose2sim_intrinsics"
PUBLISHED = {
    "cam01": (1671.5012042021037, 1671.3866928599075, 564.6403499852015, 933.0074897877159),
    "cam02": (1675.7080607483433, 1675.4079150009259, 555.7798754387691, 937.7259328417255),
}
INTRINSIC_BOARD = "checkerboard:9x6:0.05"
NOISE_PX = 0.3  # per axis, above the detector's measured noise (figure 2)
INTRINSIC_VIEWS = 25
VIEWS_PER_CAMERA = 100
SOLVER_NAMES = {"schur": "reduced camera system", "scipy": "baseline (SciPy least_squares)"}


def real_photographs() -> None:
    print("== 1. real photographs (Pose2Sim checkerboard, 4x7 inner corners, 60 mm) vs the published intrinsics")
    board = parse_board("checkerboard:4x7:0.06")
    for cam, (fx, fy, cx, cy) in PUBLISHED.items():
        t0 = time.perf_counter()
        size, views = detect_views(cam, sorted((PHOTOS / cam).glob("*.jpg")), board)
        r = calibrate_intrinsics(cam, views, board, size)
        k = r.camera.matrix
        print(
            f"  {cam}: fx {k[0, 0]:.1f} vs {fx:.1f} ({(k[0, 0] / fx - 1) * 100:+.2f} %), fy {k[1, 1]:.1f} vs {fy:.1f} "
            f"({(k[1, 1] / fy - 1) * 100:+.2f} %), principal point off by {np.hypot(k[0, 2] - cx, k[1, 2] - cy):.1f} px, "
            f"rms {r.rms_px:.3f} px, {len(r.used)}/{len(views)} images, {time.perf_counter() - t0:.1f} s"
        )


def detector_noise(rng: np.random.Generator) -> None:
    print("== 2. detector noise on rendered boards (detected minus exact projection), full-size studio cameras")
    for fisheye in (False, True):
        camera = studio_rig(2, fisheye=fisheye)[0]
        for spec in (INTRINSIC_BOARD, STUDIO_BOARD):
            board = parse_board(spec)
            errors = []
            for pose in intrinsic_views(camera, board, 6, rng):
                found = board.detect(render_board(camera, board, pose, rng=rng))
                truth = project_board(camera, board, pose)
                if found is not None:
                    exact = truth.corners[np.searchsorted(truth.ids, found.ids)]
                    errors.append(found.corners - exact)
            e = np.concatenate(errors)
            print(f"  {'fisheye' if fisheye else 'pinhole'} {spec}: per-axis rms {np.sqrt(np.mean(e**2)):.3f} px over {len(e)} corners")


def _errors(estimated, truth) -> tuple[float, float]:
    centre = max(np.linalg.norm(a.center - b.center) * 1000 for a, b in zip(estimated, truth, strict=True))
    turn = max(float(rotation_angle_deg(a.rotation @ b.rotation.T)) for a, b in zip(estimated, truth, strict=True))
    return centre, turn


def _studio_views(rig, board, rng) -> ObservationSet:
    """Board poses until the median camera has VIEWS_PER_CAMERA views."""
    poses = []
    counts = np.zeros(len(rig))
    while np.median(counts) < VIEWS_PER_CAMERA:
        batch = studio_board_poses(rig, board, 20, rng)
        for p in batch:
            counts += [project_board(c, board, camera_from_world(c, p)) is not None for c in rig]
        poses += batch
    detections = {
        c.name: {f"{k:05d}": project_board(c, board, camera_from_world(c, p), noise_px=NOISE_PX, rng=rng) for k, p in enumerate(poses)}
        for c in rig
    }
    return ObservationSet.from_mapping(rig.names, detections)


def studio_rig_figure(
    n_cameras: int, fisheye: bool, rng: np.random.Generator, *, solvers: tuple[str, ...] = ("schur",)
) -> dict[str, tuple[float, float]]:
    """Calibrate a studio rig with poses and lenses; {solver: (wall s, CPU s)} of the extrinsics."""
    rig = studio_rig(n_cameras, fisheye=fisheye)
    board_i, board_e = parse_board(INTRINSIC_BOARD), parse_board(STUDIO_BOARD)
    t0 = time.perf_counter()
    intrinsics, worst_focal, worst_pp = [], 0.0, 0.0
    for c in rig:
        poses = intrinsic_views(c, board_i, INTRINSIC_VIEWS, rng)
        views = [View(f"v{i}", project_board(c, board_i, p, noise_px=NOISE_PX, rng=rng)) for i, p in enumerate(poses)]
        r = calibrate_intrinsics(c.name, views, board_i, c.size, fisheye=fisheye)
        worst_focal = max(worst_focal, float(np.max(np.abs(np.diag(r.camera.matrix)[:2] / np.diag(c.matrix)[:2] - 1))))
        worst_pp = max(worst_pp, float(np.max(np.abs(r.camera.matrix[:2, 2] - c.matrix[:2, 2]))))
        intrinsics.append(r.camera)
    t_intr = time.perf_counter() - t0
    observations = _studio_views(rig, board_e, rng)
    views = observations.views_per_camera()
    corners = sum(o.detection.ids.size for o in observations.observations)
    print(
        f"  {n_cameras:2d} {'fisheye' if fisheye else 'pinhole'} cameras: close-up intrinsics worst focal {worst_focal * 100:.3f} %, "
        f"principal point {worst_pp:.2f} px ({t_intr:.1f} s, {INTRINSIC_VIEWS} views each); "
        f"{len(observations.view_names)} board poses, {int(np.median(views))} views a camera (min {views.min()}), {corners} corners"
    )
    truth = transform_cameras(list(rig), rig[0].rotation, rig[0].tvec)
    times = {}
    for solver in solvers:
        cpu = time.process_time()
        # The studio views refine the lenses too (a principal point off by 1 px turns a
        # camera by 0.07 deg, so the close-up intrinsics alone cannot meet the rotation goal).
        result = calibrate_extrinsics(intrinsics, board_e, observations, refine_intrinsics=True, solver=solver)
        cpu = time.process_time() - cpu
        times[solver] = (result.seconds, cpu)
        centre_mm, turn_deg = _errors(result.cameras, truth)
        refined_focal = max(float(np.max(np.abs(np.diag(a.matrix)[:2] / np.diag(b.matrix)[:2] - 1))) for a, b in zip(result.cameras, rig, strict=True))
        refined_pp = max(float(np.max(np.abs(a.matrix[:2, 2] - b.matrix[:2, 2]))) for a, b in zip(result.cameras, rig, strict=True))
        print(
            f"    {SOLVER_NAMES[solver]}: worst centre {centre_mm:.2f} mm, worst rotation {turn_deg:.4f} deg, rms {result.rms_px:.3f} px, "
            f"worst camera rms {np.nanmax(result.camera_rms_px):.3f} px; refined intrinsics: focal {refined_focal * 100:.3f} %, "
            f"principal point {refined_pp:.2f} px; extrinsics {result.seconds:.1f} s wall, {cpu:.1f} s CPU "
            f"({result.seconds / n_cameras:.2f} s a camera, {result.iterations} evaluations in the lens pass)"
        )
    return times


def growth_exponent(cameras: list[int], seconds: list[float]) -> float:
    """The slope of log(time) against log(cameras), least squares."""
    return float(np.polyfit(np.log(cameras), np.log(seconds), 1)[0])


def scaling_figure(cameras: list[int], baseline: list[int], rng: np.random.Generator) -> None:
    times: dict[str, dict[int, tuple[float, float]]] = {"schur": {}, "scipy": {}}
    for n in cameras:
        solvers = ("schur", "scipy") if n in baseline else ("schur",)
        for solver, t in studio_rig_figure(n, False, rng, solvers=solvers).items():
            times[solver][n] = t
    for solver, per in times.items():
        if len(per) < 2:
            continue
        ns = sorted(per)
        wall = growth_exponent(ns, [per[n][0] for n in ns])
        cpu = growth_exponent(ns, [per[n][1] for n in ns])
        print(f"  {SOLVER_NAMES[solver]}: time grows as cameras^{wall:.2f} (wall), ^{cpu:.2f} (CPU) over {ns} cameras")
    shared = sorted(set(times["schur"]) & set(times["scipy"]))
    if shared:
        ratios = ", ".join(f"{n}: {times['scipy'][n][0] / times['schur'][n][0]:.0f}x wall, {times['scipy'][n][1] / times['schur'][n][1]:.0f}x CPU" for n in shared)
        print(f"  speed-up over the baseline: {ratios}")


def rendered_pipeline(tmp: pathlib.Path, rng: np.random.Generator) -> None:
    print("== 4. rendered boards through the detector: 8 full-size pinhole cameras, images on disk")
    rig = studio_rig(8)
    board = parse_board(STUDIO_BOARD)
    poses = studio_board_poses(rig, board, 40, rng, min_cameras=3)
    t0 = time.perf_counter()
    write_view_folder(tmp, list(rig), STUDIO_BOARD, poses, seed=21)
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    observations = load_view_folder(tmp, list(rig), board)
    t_detect = time.perf_counter() - t0
    result = calibrate_extrinsics(list(rig), board, observations)
    truth = transform_cameras(list(rig), rig[0].rotation, rig[0].tvec)
    centre_mm, turn_deg = _errors(result.cameras, truth)
    print(
        f"  {len(observations.observations)} detections from {sum(1 for _ in tmp.rglob('*.png'))} images (render {t_render:.0f} s, "
        f"detect {t_detect:.0f} s): worst centre {centre_mm:.2f} mm, worst rotation {turn_deg:.4f} deg, rms {result.rms_px:.3f} px"
    )


def morning_check(rng: np.random.Generator) -> None:
    print("== 5. the morning check, 62 cameras, ~30 fresh views a camera: cam_10 moved 1 cm, cam_40 turned 0.5 deg")
    rig = list(studio_rig(62))
    board = parse_board(STUDIO_BOARD)
    actual = list(rig)
    actual[9] = perturb_camera(actual[9], shift_m=np.array([0.0, 0.01, 0.0]), turn_rvec=np.zeros(3))
    actual[39] = perturb_camera(actual[39], shift_m=np.zeros(3), turn_rvec=np.radians(0.5) * np.array([0.0, 1.0, 0.0]))
    poses = studio_board_poses(studio_rig(62), board, 110, rng)
    detections = {
        c.name: {f"{k:05d}": project_board(c, board, camera_from_world(c, p), noise_px=NOISE_PX, rng=rng) for k, p in enumerate(poses)}
        for c in actual
    }
    observations = ObservationSet.from_mapping([c.name for c in rig], detections)
    t0 = time.perf_counter()
    result = check_calibration(rig, board, observations)
    seconds = time.perf_counter() - t0
    flagged = [f"{c.name} ({c.move_mm:.1f} mm, {c.turn_deg:.2f} deg)" for c in result.failed]
    passed = [c for c in result.cameras if not c.reasons]
    print(
        f"  flagged: {', '.join(flagged) or 'none'}; the other {len(passed)} pass with at most "
        f"{max(c.move_mm for c in passed):.2f} mm and {max(c.turn_deg for c in passed):.3f} deg; {seconds:.0f} s"
    )


def structure_from_motion(n_cameras: int, rng: np.random.Generator) -> None:
    print(f"== 6. structure from motion over a 1 x 1 x 1.2 m textured box, {n_cameras} full-size pinhole cameras")
    rig = studio_rig(n_cameras)
    box = textured_box(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.2]), rng)
    images = [render_box(c, box, rng=rng) for c in rig]
    a, b = np.array([-0.5, -0.5, 1.2]), np.array([0.5, 0.5, 1.2])

    def marks(point: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        for c in rig:
            uv = c.project(point)
            if 0 <= uv[0] < c.size[0] and 0 <= uv[1] < c.size[1]:
                out[c.name] = uv + rng.normal(0, 0.5, 2)  # a click is good to half a pixel
        return out

    scale = (marks(a), marks(b), float(np.linalg.norm(a - b)))
    for weighted in (False, True):
        cpu = time.process_time()
        result = calibrate_from_features(list(rig), images, marks=scale, weight_by_scale=weighted)
        cpu = time.process_time() - cpu
        root = next(i for i, c in enumerate(result.cameras) if np.allclose(c.rvec, 0) and np.allclose(c.tvec, 0))
        truth = transform_cameras(list(rig), rig[root].rotation, rig[root].tvec)
        centre_mm, turn_deg = _errors(result.cameras, truth)
        turns = [float(rotation_angle_deg(e.rotation @ t.rotation.T)) for e, t in zip(result.cameras, truth, strict=True)]
        print(
            f"  {'features weighted by keypoint size' if weighted else 'every feature alike (the baseline)'}: "
            f"{len(result.points)} object points, rms {result.rms_px:.3f} px: worst centre {centre_mm:.2f} mm, "
            f"worst rotation {turn_deg:.4f} deg (median {np.median(turns):.4f}); {result.seconds:.0f} s wall, {cpu:.0f} s CPU"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, nargs="+", default=[8, 16, 32, 62])
    parser.add_argument("--baseline-cameras", type=int, nargs="*", default=[8, 16, 32], help="where the previous solver runs too")
    parser.add_argument("--sfm-cameras", type=int, default=16)
    parser.add_argument("--fisheye-cameras", type=int, default=62)
    parser.add_argument("--skip", nargs="*", default=[], choices=["real", "noise", "rig", "fisheye", "rendered", "check", "sfm"])
    args = parser.parse_args()
    rng = np.random.default_rng(2026)
    started = time.perf_counter()
    if "real" not in args.skip:
        real_photographs()
    if "noise" not in args.skip:
        detector_noise(rng)
    if "rig" not in args.skip:
        print(f"== 3. studio rig, detection noise {NOISE_PX} px per axis, poses and lenses; time against cameras")
        scaling_figure(args.cameras, args.baseline_cameras, rng)
    if "fisheye" not in args.skip:
        studio_rig_figure(args.fisheye_cameras, True, rng)
    if "rendered" not in args.skip:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            rendered_pipeline(pathlib.Path(tmp), rng)
    if "check" not in args.skip:
        morning_check(rng)
    if "sfm" not in args.skip:
        structure_from_motion(args.sfm_cameras, rng)
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
