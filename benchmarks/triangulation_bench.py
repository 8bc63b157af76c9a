"""Triangulation benchmark: speed and accuracy against aniposelib, on the paper's studio rig.

    .venv/bin/python benchmarks/triangulation_bench.py [--frames N] [--views 8 16 32 62]

Synthetic macaque poses (``inference.geometry.triangulation_synthetic``, fixed seed) seen
by ``studio_rig(V)``; 2 px noise; 20 % of the detections replaced by outliers uniform in
the image. For each V it reports our numba kernel (batched frames/s, median latency of a
loop of single-frame calls, median and p95 3D error), the NumPy path, our plain DLT on
the outlier-free data, and aniposelib 0.8 run on the same data in the same run by
``.venv-bench/bin/python`` (``CameraGroup.triangulate`` plain DLT and ``fast=True``);
without ``.venv-bench`` those columns are skipped. One core: NUMBA_NUM_THREADS=1 and the
kernel is serial. Timings depend on the machine's load, which is printed.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import json
import pathlib
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

from inference.geometry import MACAQUE, Rig, studio_rig, triangulate
from inference.geometry.triangulation_synthetic import synthetic_detections

SEED = 2020
NOISE_PX = 2.0
OUTLIER_FRACTION = 0.2
REPO = pathlib.Path(__file__).resolve().parents[1]
# The benchmark environment (README): .venv-bench beside the repo, or OMS_BENCH_PYTHON.
BENCH_PYTHON = pathlib.Path(os.environ.get("OMS_BENCH_PYTHON", REPO / ".venv-bench" / "bin" / "python"))

# Runs inside .venv-bench: aniposelib on the npz the bench wrote; prints a JSON line.
BASELINE_SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    import numpy as np, toml
    from aniposelib.cameras import CameraGroup
    calibration, data_path = sys.argv[1], sys.argv[2]
    tables = toml.load(calibration)
    data = np.load(data_path)
    names = [str(n) for n in data["camera_names"]]
    by_name = {t["name"]: t for k, t in tables.items() if k != "metadata"}
    group = CameraGroup.from_dicts([by_name[n] for n in names])  # our order, not sorted
    out = {}
    for key in ("outliers", "clean"):
        points = data[key]  # (V, N, 2)
        group.triangulate(points[:, :2], progress=False)  # jit warm-up
        for fast in (False, True):
            start = time.perf_counter()
            p3d = group.triangulate(points, progress=False, fast=fast)
            elapsed = time.perf_counter() - start
            name = ("fast_" if fast else "dlt_") + key
            np.save(data_path + "." + name + ".npy", p3d)
            out[name] = elapsed
    print(json.dumps(out))
    """
)


def _machine_load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def _errors_mm(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - truth, axis=-1).reshape(-1) * 1000.0


def plain_dlt(points2d: np.ndarray, rig: Rig) -> np.ndarray:
    """(F, V, J, 2) -> (F, J, 3): unweighted homogeneous DLT (SVD) of every usable view."""
    normalised = rig.undistort(points2d, view_axis=1)  # (F, V, J, 2)
    ok = np.isfinite(normalised[..., 0])
    x, y = np.where(ok, normalised[..., 0], 0.0), np.where(ok, normalised[..., 1], 0.0)
    p = rig.extrinsics  # (V, 3, 4)
    rows_x = x[..., None] * p[None, :, None, 2] - p[None, :, None, 0]
    rows_y = y[..., None] * p[None, :, None, 2] - p[None, :, None, 1]
    a = np.concatenate([rows_x, rows_y], axis=1) * np.concatenate([ok, ok], axis=1)[..., None]
    a = np.moveaxis(a, 2, 1)  # (F, J, 2V, 4)
    _, _, vh = np.linalg.svd(a)
    homogeneous = vh[..., -1, :]
    points = homogeneous[..., :3] / homogeneous[..., 3:]
    return np.where((ok.sum(axis=1) >= 2)[..., None], points, np.nan)


def _time_batched(
    points2d: np.ndarray, rig: Rig, backend: str, repeats: int = 3
) -> tuple[float, float]:
    """(frames per wall-clock second, frames per CPU second of this process), best of ``repeats``.

    On a machine shared with other work the two differ: the CPU figure leaves out the
    time this process waited for a core.
    """
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        triangulate(points2d, rig, skeleton=MACAQUE, backend=backend)
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return points2d.shape[0] / best_wall, points2d.shape[0] / best_cpu


def _single_frame_ms(points2d: np.ndarray, rig: Rig, calls: int) -> float:
    triangulate(points2d[0], rig, skeleton=MACAQUE)
    times = np.empty(calls)
    for i in range(calls):
        frame = points2d[i % points2d.shape[0]]
        start = time.perf_counter()
        triangulate(frame, rig, skeleton=MACAQUE)
        times[i] = time.perf_counter() - start
    return float(np.median(times) * 1000.0)


def _aniposelib(
    rig: Rig, outliers: np.ndarray, clean: np.ndarray, workdir: pathlib.Path
) -> dict | None:
    """aniposelib's plain DLT and fast triangulation, in .venv-bench; None if unavailable."""
    if not BENCH_PYTHON.exists():
        return None
    calibration = workdir / f"rig{len(rig)}.toml"
    rig.save(calibration)
    data_path = workdir / f"rig{len(rig)}.npz"
    flatten = lambda p: np.moveaxis(p, 1, 0).reshape(len(rig), -1, 2)  # noqa: E731
    np.savez(
        data_path,
        outliers=flatten(outliers),
        clean=flatten(clean),
        camera_names=np.array(rig.names),
    )
    script = workdir / "baseline.py"
    script.write_text(BASELINE_SCRIPT)
    done = subprocess.run(
        [str(BENCH_PYTHON), str(script), str(calibration), str(data_path)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    if done.returncode != 0:
        print(
            f"aniposelib baseline failed (exit {done.returncode}):\n{done.stderr[-2000:]}",
            file=sys.stderr,
        )
        return None
    seconds = json.loads(done.stdout.strip().splitlines()[-1])
    shape = outliers.shape[0], outliers.shape[2], 3
    results = {}
    for name, elapsed in seconds.items():
        results[name] = (np.load(f"{data_path}.{name}.npy").reshape(shape), elapsed)
    return results


def bench_views(n_views: int, n_frames: int, baseline_frames: int, workdir: pathlib.Path) -> dict:
    rig = studio_rig(n_views)
    noisy = synthetic_detections(
        rig, n_frames, seed=SEED, noise_px=NOISE_PX, outlier_fraction=OUTLIER_FRACTION
    )
    clean = synthetic_detections(rig, n_frames, seed=SEED, noise_px=NOISE_PX)
    truth = noisy.points3d
    row: dict = {"views": n_views}
    ours = triangulate(noisy.points2d, rig, skeleton=MACAQUE, backend="numba")
    row["fps"], row["cpu_fps"] = _time_batched(noisy.points2d, rig, "numba")
    row["single_ms"] = _single_frame_ms(noisy.points2d, rig, calls=500)
    numpy_frames = min(n_frames, 200)
    row["numpy_fps"], _ = _time_batched(noisy.points2d[:numpy_frames], rig, "numpy", repeats=1)
    errors = _errors_mm(ours.points3d, truth)
    row["median_mm"], row["p95_mm"] = np.nanmedian(errors), np.nanpercentile(errors, 95)
    row["valid"] = float(ours.valid.mean())
    row["clean_median_mm"] = np.nanmedian(
        _errors_mm(triangulate(clean.points2d, rig, skeleton=MACAQUE).points3d, truth)
    )
    row["dlt_clean_median_mm"] = np.nanmedian(_errors_mm(plain_dlt(clean.points2d, rig), truth))
    # aniposelib on a subset (its fast path is ~40 frames/s at 62 views); ours on the same.
    sub = slice(0, baseline_frames)
    row["sub_median_mm"] = np.nanmedian(_errors_mm(ours.points3d[sub], truth[sub]))
    baseline = _aniposelib(rig, noisy.points2d[sub], clean.points2d[sub], workdir)
    if baseline is not None:
        for name, (points, elapsed) in baseline.items():
            e = _errors_mm(points, truth[sub])
            row[f"anipose_{name}_median_mm"] = np.nanmedian(e)
            row[f"anipose_{name}_p95_mm"] = np.nanpercentile(e, 95)
            row[f"anipose_{name}_fps"] = baseline_frames / elapsed
    return row


def _print_table(rows: list[dict]) -> None:
    print("\nours (numba, 1 core), on 2 px noise + 20 % outliers unless marked clean")
    print(
        f"{'views':>5} {'frames/s':>9} {'f/CPU-s':>8} {'1-frame ms':>10} {'median mm':>9} {'p95 mm':>7} {'valid':>6} "
        f"{'numpy f/s':>9} {'clean mm':>8} {'DLT clean mm':>12}"
    )
    for r in rows:
        print(
            f"{r['views']:>5} {r['fps']:>9.0f} {r['cpu_fps']:>8.0f} {r['single_ms']:>10.3f} {r['median_mm']:>9.2f} {r['p95_mm']:>7.2f} "
            f"{r['valid']:>6.3f} {r['numpy_fps']:>9.0f} {r['clean_median_mm']:>8.2f} {r['dlt_clean_median_mm']:>12.2f}"
        )
    if "anipose_fast_outliers_fps" not in rows[0]:
        print(f"\naniposelib baseline skipped: {BENCH_PYTHON} is missing")
        return
    print("\naniposelib 0.8 on the same data (first frames of each set), same run")
    print(
        f"{'views':>5} {'ours mm':>7} {'fast f/s':>8} {'fast mm':>7} {'fast p95':>8} {'DLT mm':>7} {'DLT p95':>8} "
        f"{'DLT f/s':>8} {'DLT clean mm':>12} {'ours/fast':>9}"
    )
    for r in rows:
        print(
            f"{r['views']:>5} {r['sub_median_mm']:>7.2f} {r['anipose_fast_outliers_fps']:>8.1f} "
            f"{r['anipose_fast_outliers_median_mm']:>7.2f} {r['anipose_fast_outliers_p95_mm']:>8.1f} "
            f"{r['anipose_dlt_outliers_median_mm']:>7.1f} {r['anipose_dlt_outliers_p95_mm']:>8.1f} "
            f"{r['anipose_dlt_outliers_fps']:>8.0f} {r['anipose_dlt_clean_median_mm']:>12.2f} "
            f"{r['sub_median_mm'] / r['anipose_fast_outliers_median_mm']:>9.2f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames per rig for our timings")
    parser.add_argument(
        "--baseline-frames", type=int, default=200, help="frames given to aniposelib"
    )
    parser.add_argument("--views", type=int, nargs="+", default=[8, 16, 32, 62])
    args = parser.parse_args()
    print(
        f"triangulation bench: seed {SEED}, {args.frames} frames x 13 landmarks, {NOISE_PX} px noise, "
        f"{OUTLIER_FRACTION:.0%} outliers; {_machine_load()}"
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="triangulation-bench-") as tmp:
        for n_views in args.views:
            rows.append(
                bench_views(
                    n_views, args.frames, min(args.baseline_frames, args.frames), pathlib.Path(tmp)
                )
            )
            print(f"  {n_views} views done", flush=True)
    _print_table(rows)
    print(f"\nafter: {_machine_load()}")


if __name__ == "__main__":
    main()
