"""Triangulation on lab-like rigs at default settings, beside DLT, a Pose2Sim-style method and aniposelib.

    .venv/bin/python benchmarks/real_rig_bench.py [--frames 300] [--sweep]

Fixed seed. Data that looks like a real lab, not like our studio:

- rigs: synthetic 4- and 6-camera rings (1920x1080, focal 800-2000 px drawn per camera,
  mild radial distortion), and the real 4-camera Pose2Sim calibration
  (``/work/shared/data/pose2sim_demo_calib_scene.toml``, 1088x1920, f ~ 1675 px);
- subjects: a person (COCO's 17 keypoints, ~1.7 m) and a macaque (the 13 landmarks,
  ~0.5 m), moving smoothly with fixed bone lengths;
- detector-like noise: Student-t (3 degrees of freedom, heavy-tailed), median 5-10 px
  per camera; 10 % of detections missing, 10 % low-confidence (confidence 0.05-0.3,
  three times the noise), the rest confidence 0.5-1; off-image detections missing;
- the outlier model: 20 % of one view's detections shifted 50-150 px.

Methods: ours at defaults (``triangulate``), our weighted DLT on every view
(``mode="dlt"``), unweighted SVD DLT, a Pose2Sim-style method (all views first, then drop
views, best subset first, while the mean reprojection error exceeds 15 px; NaN if no
subset of 2 or more views gets there), and aniposelib 0.8 ``triangulate(fast=True)`` run by
the benchmark environment's Python (``.venv-bench`` beside the repo, or ``OMS_BENCH_PYTHON``).
Figures: coverage (valid among points seen by >= 2 views), median/p95 reprojection error
over every present view (px), bone-length variation (std/mean over time, mean over
bones), median frame-to-frame acceleration (mm/frame^2; the truth's in the header), 3D
error to the truth (mm), and how far the points whose detection was shifted move (mm).
``--sweep`` adds a table over thresholds and min_inliers (how the default was chosen).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

from inference.geometry import COCO, MACAQUE, Camera, Rig, Skeleton, triangulate, warm_up
from inference.geometry.triangulation_synthetic import (
    macaque_motion,
    project_detections,
    smooth_noise,
)

SEED = 2026
REPO = pathlib.Path(__file__).resolve().parents[1]
REAL_CALIBRATION = pathlib.Path("/work/shared/data/pose2sim_demo_calib_scene.toml")
POSE2SIM_THRESHOLD_PX = 15.0  # Pose2Sim's default reproj_error_threshold_triangulation
T3_MEDIAN_RADIUS = None  # computed once: median radius of a standard 2D Student-t(3) draw

# A standing person facing +x, metres (COCO order).
PERSON_TEMPLATE_M = np.array(
    [
        [0.10, 0.00, 1.62], [0.08, 0.03, 1.66], [0.08, -0.03, 1.66], [0.00, 0.07, 1.63],
        [0.00, -0.07, 1.63], [0.00, 0.18, 1.42], [0.00, -0.18, 1.42], [0.00, 0.20, 1.12],
        [0.00, -0.20, 1.12], [0.05, 0.20, 0.86], [0.05, -0.20, 0.86], [0.00, 0.10, 0.92],
        [0.00, -0.10, 0.92], [0.02, 0.10, 0.50], [0.02, -0.10, 0.50], [0.00, 0.10, 0.08],
        [0.00, -0.10, 0.08],
    ]
)  # fmt: skip

BASELINE_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np, toml
    from aniposelib.cameras import CameraGroup
    calibration, data_path = sys.argv[1], sys.argv[2]
    tables = toml.load(calibration)
    data = np.load(data_path)
    names = [str(n) for n in data["camera_names"]]
    by_name = {t["name"]: t for k, t in tables.items() if k != "metadata"}
    group = CameraGroup.from_dicts([by_name[n] for n in names])  # our order, not sorted
    for key in data.files:
        if key.startswith("points_"):
            np.save(data_path + "." + key + ".npy", group.triangulate(data[key], progress=False, fast=True))
    print(json.dumps({"ok": True}))
    """
)


def person_motion(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    """(F, 17, 3) a smooth random walk of the person with fixed bone lengths."""
    parents = COCO.parents
    points = np.zeros((n_frames, COCO.n_landmarks, 3))
    wander = smooth_noise(rng, n_frames, 3, 15.0) * np.array([0.5, 0.5, 0.02])
    points[:, COCO.root] = PERSON_TEMPLATE_M[COCO.root] + wander
    yaw = np.cumsum(smooth_noise(rng, n_frames, 1, 10)[:, 0]) * 0.02
    c, s = np.cos(yaw), np.sin(yaw)
    for parent, child in COCO.edges:
        rest = PERSON_TEMPLATE_M[child] - PERSON_TEMPLATE_M[parents[child]]
        length = np.linalg.norm(rest)
        d = rest / length + 0.2 * smooth_noise(rng, n_frames, 3, 6)
        d = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
        points[:, child] = points[:, parent] + length * d / np.linalg.norm(d, axis=1, keepdims=True)
    return points


def ring_rig(rng: np.random.Generator, n_cameras: int) -> Rig:
    """A lab ring of cameras around the origin, 1920x1080, focal 800-2000 px each."""
    cameras = []
    for i in range(n_cameras):
        angle = 2 * np.pi * i / n_cameras + rng.uniform(-0.2, 0.2)
        radius = rng.uniform(3.0, 4.0)
        position = np.array([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(1.0, 2.5)])
        focal = rng.uniform(800.0, 2000.0)
        matrix = np.array([[focal, 0.0, 960.0], [0.0, focal, 540.0], [0.0, 0.0, 1.0]])
        distortion = np.array([rng.uniform(-0.1, 0.05), rng.uniform(-0.02, 0.02), 0.0, 0.0])
        cameras.append(
            Camera.look_at(
                f"lab_{i + 1}", position, np.array([0.0, 0.0, 0.8]), size=(1920, 1080),
                matrix=matrix, distortion=distortion,
            )
        )  # fmt: skip
    return Rig(cameras)


def _look_at_floor(rig: Rig) -> np.ndarray:
    """Where the rig's optical axes pass nearest each other, dropped to the floor (z = 0)."""
    axes = np.stack([c.rotation[2] for c in rig])
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    point = np.linalg.solve(projectors.sum(0), np.einsum("vij,vj->i", projectors, rig.centers))
    return np.array([point[0], point[1], 0.0])


def _t3_median_radius() -> float:
    global T3_MEDIAN_RADIUS
    if T3_MEDIAN_RADIUS is None:
        draws = np.random.default_rng(0).standard_t(3, (200_000, 2))
        T3_MEDIAN_RADIUS = float(np.median(np.linalg.norm(draws, axis=1)))
    return T3_MEDIAN_RADIUS


def detect(rig: Rig, truth: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(F, V, J, 2) detector-like detections and (F, V, J) confidence of ``truth``."""
    clean = project_detections(rig, truth)
    n_frames, n_views, n_joints = clean.shape[:3]
    median_px = rng.uniform(5.0, 10.0, n_views)
    scale = (median_px / _t3_median_radius())[None, :, None, None]
    kind = rng.uniform(size=(n_frames, n_views, n_joints))
    low = (kind >= 0.1) & (kind < 0.2)
    confidence = np.where(
        low, rng.uniform(0.05, 0.3, kind.shape), rng.uniform(0.5, 1.0, kind.shape)
    )
    noise = rng.standard_t(3, clean.shape) * scale * np.where(low, 3.0, 1.0)[..., None]
    points2d = clean + noise
    missing = (kind < 0.1) | ~np.isfinite(clean[..., 0])
    points2d[missing] = np.nan
    confidence[missing] = 0.0
    return points2d, confidence


def shift_one_view(points2d: np.ndarray, rng: np.random.Generator, view: int = 0) -> np.ndarray:
    """20 % of one view's detections shifted 50-150 px in a random direction."""
    out = points2d.copy()
    chosen = rng.uniform(size=points2d.shape[0:1] + points2d.shape[2:3]) < 0.2  # (F, J)
    angle = rng.uniform(0, 2 * np.pi, chosen.shape)
    size = rng.uniform(50.0, 150.0, chosen.shape)
    offset = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * size[..., None]
    out[:, view] += np.where(chosen[..., None], offset, 0.0)
    return out


# -- the baselines -------------------------------------------------------------------


def svd_dlt(
    points2d: np.ndarray, rig: Rig, mask: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """(F, V, J, 2) -> (F, J, 3): homogeneous DLT (SVD) of the views in ``mask`` (F, V, J)."""
    normalised = rig.undistort(points2d, view_axis=1)
    ok = mask & np.isfinite(normalised[..., 0])
    w = np.ones(ok.shape) if weights is None else weights
    w = np.where(ok, w, 0.0)
    x, y = np.where(ok, normalised[..., 0], 0.0), np.where(ok, normalised[..., 1], 0.0)
    p = rig.extrinsics  # (V, 3, 4)
    rows_x = (x[..., None] * p[None, :, None, 2] - p[None, :, None, 0]) * w[..., None]
    rows_y = (y[..., None] * p[None, :, None, 2] - p[None, :, None, 1]) * w[..., None]
    a = np.moveaxis(np.concatenate([rows_x, rows_y], axis=1), 2, 1)  # (F, J, 2V, 4)
    _, _, vh = np.linalg.svd(a)
    homogeneous = vh[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        points = homogeneous[..., :3] / homogeneous[..., 3:]
    return np.where((ok.sum(axis=1) >= 2)[..., None], points, np.nan)


def _view_errors(points3d: np.ndarray, points2d: np.ndarray, rig: Rig) -> np.ndarray:
    """(F, V, J) distorted-pixel distance of each detection from the point's projection."""
    projected = np.moveaxis(rig.project(points3d), 0, 1)  # (F, V, J, 2)
    return np.linalg.norm(projected - points2d, axis=-1)


def pose2sim_style(points2d: np.ndarray, confidence: np.ndarray, rig: Rig) -> np.ndarray:
    """All views first; then, for ever fewer views, the best subset, until the mean error is low."""
    n_views = points2d.shape[1]
    present = np.isfinite(points2d[..., 0]) & (confidence > 0)
    out = np.full(points2d.shape[:1] + points2d.shape[2:3] + (3,), np.nan)
    done = np.zeros(out.shape[:2], dtype=bool)
    for size in range(n_views, 1, -1):
        best_error = np.full(out.shape[:2], np.inf)
        best = np.full(out.shape, np.nan)
        for subset in itertools.combinations(range(n_views), size):
            chosen = np.zeros(n_views, dtype=bool)
            chosen[list(subset)] = True
            mask = present & chosen[None, :, None]
            points = svd_dlt(points2d, rig, mask, confidence)
            with np.errstate(invalid="ignore"):
                errors = np.where(mask, _view_errors(points, points2d, rig), 0.0)
                mean = errors.sum(axis=1) / mask.sum(axis=1)
            usable = (mask.sum(axis=1) == size) & np.isfinite(mean)
            better = usable & (mean < best_error)
            best_error = np.where(better, mean, best_error)
            best = np.where(better[..., None], points, best)
        accept = ~done & (best_error < POSE2SIM_THRESHOLD_PX)
        out[accept] = best[accept]
        done |= accept
    return out


def aniposelib_fast(rig: Rig, sets: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """aniposelib 0.8 triangulate(fast=True) of each (F, V, J, 2) set, or None without it."""
    python = pathlib.Path(
        os.environ.get("OMS_BENCH_PYTHON", REPO / ".venv-bench" / "bin" / "python")
    )
    if not python.exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        calibration = pathlib.Path(tmp) / "calibration.toml"
        rig.save(calibration)
        data_path = str(pathlib.Path(tmp) / "data.npz")
        arrays = {
            f"points_{k}": np.moveaxis(v, 1, 0).reshape(v.shape[1], -1, 2) for k, v in sets.items()
        }
        np.savez(data_path, camera_names=np.array(rig.names), **arrays)
        script = pathlib.Path(tmp) / "baseline.py"
        script.write_text(BASELINE_SCRIPT)
        done = subprocess.run(
            [str(python), str(script), str(calibration), data_path], capture_output=True, text=True
        )
        if done.returncode != 0:
            print(f"aniposelib failed: {done.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            return None
        out = {}
        for key, value in sets.items():
            points = np.load(f"{data_path}.points_{key}.npy")
            out[key] = points.reshape(value.shape[0], value.shape[2], 3)
        return out


# -- figures -------------------------------------------------------------------------


def figures(
    skeleton: Skeleton,
    rig: Rig,
    truth: np.ndarray,
    clean: tuple[np.ndarray, np.ndarray],
    shifted_points2d: np.ndarray,
    clean_out: np.ndarray,
    shifted_out: np.ndarray,
) -> dict[str, float]:
    points2d, confidence = clean
    present = np.isfinite(points2d[..., 0]) & (confidence > 0)
    seen = present.sum(axis=1) >= 2
    valid = np.isfinite(clean_out[..., 0])
    errors = _view_errors(clean_out, points2d, rig)[present & valid[:, None, :]]
    edges = np.array(skeleton.edges)
    lengths = np.linalg.norm(clean_out[:, edges[:, 1]] - clean_out[:, edges[:, 0]], axis=-1)
    with np.errstate(invalid="ignore"):
        spread = np.nanstd(lengths, axis=0) / np.nanmean(lengths, axis=0)
    acceleration = np.linalg.norm(clean_out[2:] - 2 * clean_out[1:-1] + clean_out[:-2], axis=-1)
    # Over the points whose detection in the shifted view was moved (the others barely move).
    affected = present[:, 0] & np.any(shifted_points2d[:, 0] != points2d[:, 0], axis=-1)
    move = np.linalg.norm(shifted_out - clean_out, axis=-1)[affected]
    move = move[np.isfinite(move)] * 1000.0
    shifted_valid = np.isfinite(shifted_out[..., 0])
    return {
        "coverage": float(valid[seen].mean()),
        "coverage_shifted": float(shifted_valid[seen].mean()),
        "median_px": float(np.median(errors)),
        "p95_px": float(np.percentile(errors, 95)),
        "bone_var": float(np.nanmean(spread)),
        "accel_mm": float(np.nanmedian(acceleration) * 1000.0),
        "err_mm": float(np.nanmedian(np.linalg.norm(clean_out - truth, axis=-1)) * 1000.0),
        "move_med_mm": float(np.median(move)) if move.size else float("nan"),
        "move_p95_mm": float(np.percentile(move, 95)) if move.size else float("nan"),
    }


def scenarios(n_frames: int) -> list[tuple[str, Rig, Skeleton, np.ndarray]]:
    rng = np.random.default_rng(SEED)
    rigs = [("ring4", ring_rig(rng, 4)), ("ring6", ring_rig(rng, 6))]
    if REAL_CALIBRATION.exists():
        rigs.append(("pose2sim4", Rig.load(REAL_CALIBRATION)))
    else:
        print(f"(no {REAL_CALIBRATION}: the real-calibration rows are skipped)", file=sys.stderr)
    out = []
    for rig_name, rig in rigs:
        floor = _look_at_floor(rig)
        person = person_motion(rng, n_frames) + floor
        macaque = macaque_motion(rng, n_frames) + floor - np.array([0.0, 0.0, 0.35])
        out.append((f"{rig_name}/person", rig, COCO, person))
        out.append((f"{rig_name}/macaque", rig, MACAQUE, macaque))
    return out


def run(n_frames: int, sweep: bool) -> None:
    warm_up()  # the compile is not the first data set's time
    rng = np.random.default_rng(SEED + 1)
    data = []
    for name, rig, skeleton, truth in scenarios(n_frames):
        points2d, confidence = detect(rig, truth, rng)
        shifted = shift_one_view(points2d, rng)
        data.append((name, rig, skeleton, truth, points2d, confidence, shifted))

    def ours(**kwargs):
        def method(rig, skeleton, points2d, confidence):
            return triangulate(points2d, rig, confidence, skeleton=skeleton, **kwargs).points3d

        return method

    methods = {
        "ours (defaults)": ours(),
        "ours mode=dlt": ours(mode="dlt"),
        "SVD DLT": lambda rig, skeleton, p, c: svd_dlt(p, rig, np.isfinite(p[..., 0]) & (c > 0)),
        "Pose2Sim-style": lambda rig, skeleton, p, c: pose2sim_style(p, c, rig),
    }
    header = (
        f"{'data':18s} {'method':18s} {'cover':>6s} {'cov_sh':>6s} {'med px':>7s} {'p95 px':>7s} "
        f"{'bone var':>8s} {'accel':>6s} {'err mm':>7s} {'move med':>8s} {'move p95':>8s} {'ms':>7s}"
    )
    print(header)
    print("-" * len(header))
    rows = {}
    for name, rig, skeleton, truth, points2d, confidence, shifted in data:
        truth_accel = (
            np.median(np.linalg.norm(truth[2:] - 2 * truth[1:-1] + truth[:-2], axis=-1)) * 1000
        )
        for label, method in methods.items():
            started = time.perf_counter()
            clean_out = method(rig, skeleton, points2d, confidence)
            elapsed = (time.perf_counter() - started) * 1000
            shifted_out = method(rig, skeleton, shifted, confidence)
            rows[(name, label)] = f = figures(
                skeleton, rig, truth, (points2d, confidence), shifted, clean_out, shifted_out
            )
            print(_row(name, label, f, elapsed))
        baseline = aniposelib_fast(rig, {"clean": points2d, "shifted": shifted})
        if baseline is not None:
            f = figures(
                skeleton,
                rig,
                truth,
                (points2d, confidence),
                shifted,
                baseline["clean"],
                baseline["shifted"],
            )
            rows[(name, "aniposelib fast")] = f
            print(_row(name, "aniposelib fast", f, float("nan")))
        print(f"{'':18s} (truth: median acceleration {truth_accel:.2f} mm/frame^2)")
    print(json.dumps({f"{k[0]}|{k[1]}": v for k, v in rows.items()}), file=sys.stderr)
    if sweep:
        _sweep(data)


def _row(name: str, label: str, f: dict[str, float], elapsed_ms: float) -> str:
    return (
        f"{name:18s} {label:18s} {f['coverage']:6.3f} {f['coverage_shifted']:6.3f} {f['median_px']:7.2f} "
        f"{f['p95_px']:7.2f} {f['bone_var']:8.4f} {f['accel_mm']:6.2f} {f['err_mm']:7.2f} "
        f"{f['move_med_mm']:8.2f} {f['move_p95_mm']:8.2f} {elapsed_ms:7.1f}"
    )


def _sweep(data: list) -> None:
    print("\nthreshold sweep (ours, robust): mean over the data sets above")
    print(
        f"{'mrad':>5s} {'min_in':>6s} {'cover':>6s} {'bone var':>8s} {'accel':>6s} {'move med':>8s} {'move p95':>8s}"
    )
    for threshold in (10.0, 15.0, 20.0, 25.0, 30.0, 40.0):
        for min_inliers in (2, 3):
            table = []
            for _name, rig, skeleton, truth, points2d, confidence, shifted in data:
                kwargs = {
                    "skeleton": skeleton,
                    "threshold_mrad": threshold,
                    "min_inliers": min_inliers,
                }
                clean_out = triangulate(points2d, rig, confidence, **kwargs).points3d
                shifted_out = triangulate(shifted, rig, confidence, **kwargs).points3d
                table.append(
                    figures(
                        skeleton,
                        rig,
                        truth,
                        (points2d, confidence),
                        shifted,
                        clean_out,
                        shifted_out,
                    )
                )
            mean = {k: float(np.mean([t[k] for t in table])) for k in table[0]}
            print(
                f"{threshold:5.0f} {min_inliers:6d} {mean['coverage']:6.3f} {mean['bone_var']:8.4f} "
                f"{mean['accel_mm']:6.2f} {mean['move_med_mm']:8.2f} {mean['move_p95_mm']:8.2f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--sweep", action="store_true", help="also sweep threshold and min_inliers")
    args = parser.parse_args()
    one, _, _ = os.getloadavg()
    print(
        f"seed {SEED}, {args.frames} frames a data set; load average {one:.2f} (1 min) on {os.cpu_count()} CPUs"
    )
    run(args.frames, args.sweep)


if __name__ == "__main__":
    main()
