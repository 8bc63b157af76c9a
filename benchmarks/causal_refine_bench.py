"""The causal refiner's time per frame at 8, 16, 32 and 62 views: compiled vs the reference.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/causal_refine_bench.py [--frames 120] [--views 8 16 32 62]

The scene of ``refinement_bench.py`` (a macaque-sized skeleton on a smooth random walk,
3 px noise, 10 % outliers 20-300 px off, fixed seed) seen by ``studio_rig(V)``; per-frame
RANSAC triangulation gives each frame's start, then ``CausalRefiner`` (lag 5, window 15,
3 iterations a frame: the defaults) runs once with the reference solver
(``CausalSolver.SPARSE``: SequenceProblem, scipy sparse, banded Cholesky; the solver
before this change) and once with the compiled one (``CausalSolver.COMPILED``). Time is
per ``push``, after the first 20 frames (the window filling, numba's compilation):
median and p99 of the thread's CPU time (``time.thread_time``: one core's work, not
counting time the OS gave to other processes on a shared machine) and the median wall
time. BLAS is held to one thread. Accuracy: median 3D error against the truth of both,
and the largest difference between their outputs.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # one core: before NumPy loads BLAS

import argparse  # noqa: E402
import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

from inference.geometry.causal_refine import CausalRefiner, CausalSolver  # noqa: E402
from inference.geometry.studio_rig import studio_rig  # noqa: E402
from inference.geometry.triangulation import triangulate  # noqa: E402
from inference.geometry.triangulation_synthetic import macaque_motion, observe_motion  # noqa: E402

NOISE_PX = 3.0
OUTLIER_FRACTION = 0.10
OUTLIER_OFFSET_PX = (20.0, 300.0)
WANDER_M = (0.3, 0.3, 0.05)
WANDER_SIGMA_FRAMES = 20.0
WARM_FRAMES = 20


def run(rig, points2d, initial, solver: CausalSolver) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, J, 3) refined, (pushes,) CPU seconds, (pushes,) wall seconds."""
    refiner = CausalRefiner(rig, solver=solver)
    out, cpu, wall = [], [], []
    for f in range(points2d.shape[0]):
        result = SimpleNamespace(points3d=initial.points3d[f], inliers=initial.inliers[f], swapped=initial.swapped[f])
        c0, w0 = time.thread_time(), time.perf_counter()
        frame = refiner.push(points2d[f], result)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        if frame is not None:
            out.append(frame)
    refined = np.concatenate([np.stack(out), refiner.flush()])
    return refined, np.array(cpu[WARM_FRAMES:]), np.array(wall[WARM_FRAMES:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--seed", type=int, default=2020)
    parser.add_argument("--views", type=int, nargs="+", default=[8, 16, 32, 62])
    args = parser.parse_args()
    print(
        f"{args.frames} frames, {NOISE_PX:g} px noise, {OUTLIER_FRACTION:.0%} outliers, seed {args.seed}; "
        f"ms per frame after {WARM_FRAMES} (CPU time of the pushing thread; wall median)"
    )
    header = (
        f"{'views':>5s} {'solver':>9s} {'cpu p50':>8s} {'cpu p99':>8s} {'wall p50':>8s} "
        f"{'err mm':>7s} {'speed-up':>8s} {'max |new-old| m':>15s}"
    )
    print(header)
    print("-" * len(header))
    for n_views in args.views:
        rng = np.random.default_rng(args.seed)
        rig = studio_rig(n_views)
        truth = macaque_motion(rng, args.frames, wander_m=WANDER_M, wander_sigma_frames=WANDER_SIGMA_FRAMES)
        points2d, _ = observe_motion(
            rig, truth, rng, noise_px=NOISE_PX, outlier_fraction=OUTLIER_FRACTION, outlier_offset_px=OUTLIER_OFFSET_PX
        )
        initial = triangulate(points2d, rig)
        results = {solver: run(rig, points2d, initial, solver) for solver in (CausalSolver.SPARSE, CausalSolver.COMPILED)}
        old_cpu = np.median(results[CausalSolver.SPARSE][1])
        difference = float(np.nanmax(np.abs(results[CausalSolver.COMPILED][0] - results[CausalSolver.SPARSE][0])))
        for solver, (refined, cpu, wall) in results.items():
            error = float(np.nanmedian(np.linalg.norm(refined - truth, axis=-1)))
            new = solver is CausalSolver.COMPILED
            print(
                f"{n_views:5d} {solver.value:>9s} {np.median(cpu) * 1e3:8.2f} {np.percentile(cpu, 99) * 1e3:8.2f} "
                f"{np.median(wall) * 1e3:8.2f} {error * 1e3:7.3f} "
                f"{(old_cpu / np.median(cpu) if new else 1.0):7.1f}x {(f'{difference:.1e}' if new else ''):>15s}"
            )


if __name__ == "__main__":
    main()
