"""Sequence refinement vs per-frame RANSAC triangulation on a synthetic macaque.

A smooth random walk of a macaque-sized skeleton with fixed bone lengths
(``triangulation_synthetic.macaque_motion``, fixed seed) is seen by ``studio_rig(8)``;
every detection gets 3 px Gaussian noise and 10 % of them are outliers, displaced
20-300 px in a random direction (near misses, a neighbouring limb, and far off). The baseline is ``inference.geometry.triangulation.triangulate`` (per-frame
RANSAC); the offline ``refine_sequence`` and the causal ``CausalRefiner`` start from it.
Prints the median 3D error, its cut vs RANSAC, the spread of each limb's length over
time (std / mean; max and mean over limbs), the worst limb-length error, and run time
per frame.

    .venv/bin/python benchmarks/refinement_bench.py [--frames 300] [--seed 2020] [--views 8]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from inference.geometry.causal_refine import CausalRefiner
from inference.geometry.limbs import limb_length_spread, median_limb_lengths
from inference.geometry.refine import refine_sequence
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import triangulate
from inference.geometry.triangulation_synthetic import (
    MOTION_BONE_LENGTHS_M,
    macaque_motion,
    observe_motion,
)

N_VIEWS = 8
NOISE_PX = 3.0
OUTLIER_FRACTION = 0.10
OUTLIER_OFFSET_PX = (20.0, 300.0)
RATE_HZ = 30.0
# The root wanders ~0.3 m (~0.5 m/s), more widely than in the unit tests.
WANDER_M = (0.3, 0.3, 0.05)
WANDER_SIGMA_FRAMES = 20.0
CAUSAL_SETTINGS = ((0, 8), (2, 10), (5, 15))  # (lag_frames, window_frames)


@dataclass(frozen=True)
class Row:
    method: str
    points3d: np.ndarray
    seconds: float


def run_causal(points2d: np.ndarray, rig: Rig, initial, lag: int, window: int) -> np.ndarray:
    refiner = CausalRefiner(rig, lag_frames=lag, window_frames=window)
    out = []
    for f in range(points2d.shape[0]):
        # One frame of the batch result, as a live loop's single-frame triangulate gives it.
        frame_result = SimpleNamespace(
            points3d=initial.points3d[f], inliers=initial.inliers[f], swapped=initial.swapped[f]
        )
        frame = refiner.push(points2d[f], frame_result)
        if frame is not None:
            out.append(frame)
    return np.concatenate([np.stack(out), refiner.flush()])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=2020)
    parser.add_argument("--views", type=int, default=N_VIEWS, help="cameras of studio_rig")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rig = studio_rig(args.views)
    truth = macaque_motion(
        rng, args.frames, wander_m=WANDER_M, wander_sigma_frames=WANDER_SIGMA_FRAMES
    )
    points2d, _ = observe_motion(
        rig,
        truth,
        rng,
        noise_px=NOISE_PX,
        outlier_fraction=OUTLIER_FRACTION,
        outlier_offset_px=OUTLIER_OFFSET_PX,
    )

    triangulate(points2d[:2], rig)  # compile the kernel outside the timing
    t0 = time.perf_counter()
    initial = triangulate(points2d, rig, skeleton=MACAQUE)
    rows = [Row("per-frame RANSAC (triangulate)", initial.points3d, time.perf_counter() - t0)]
    t0 = time.perf_counter()
    # Both refiners take the raw detections and apply triangulation's left/right swaps.
    offline = refine_sequence(points2d, rig, initial)
    rows.append(Row("offline refine_sequence", offline.points3d, time.perf_counter() - t0))
    for lag, window in CAUSAL_SETTINGS:
        t0 = time.perf_counter()
        causal = run_causal(points2d, rig, initial, lag, window)
        rows.append(Row(f"causal lag {lag}, window {window}", causal, time.perf_counter() - t0))

    n_frames = args.frames
    print(
        f"{n_frames} frames at {RATE_HZ:g} Hz, studio_rig({args.views}), {NOISE_PX:g} px noise, "
        f"{OUTLIER_FRACTION:.0%} outliers {OUTLIER_OFFSET_PX[0]:g}-{OUTLIER_OFFSET_PX[1]:g} px off, "
        f"seed {args.seed}"
    )
    header = (
        f"{'method':34s} {'median err mm':>13s} {'cut':>6s} {'max spread %':>12s} "
        f"{'mean spread %':>13s} {'limb err mm':>11s} {'ms/frame':>9s}"
    )
    print(header)
    print("-" * len(header))
    baseline = float(np.nanmedian(np.linalg.norm(initial.points3d - truth, axis=-1)))
    for row in rows:
        error = float(np.nanmedian(np.linalg.norm(row.points3d - truth, axis=-1)))
        spread = limb_length_spread(row.points3d) * 100.0
        limb_error = (
            np.nanmax(np.abs(median_limb_lengths(row.points3d) - MOTION_BONE_LENGTHS_M)) * 1e3
        )
        cut = 1.0 - error / baseline
        print(
            f"{row.method:34s} {error * 1e3:13.2f} {cut:6.0%} {np.nanmax(spread):12.2f} "
            f"{np.nanmean(spread):13.2f} {limb_error:11.2f} {row.seconds / n_frames * 1e3:9.2f}"
        )
    missing = int(np.isnan(rows[0].points3d).any(axis=-1).sum())
    print(
        f"RANSAC left {missing} of {n_frames * MACAQUE.n_landmarks} landmarks NaN; "
        f"refinement left {int(np.isnan(offline.points3d).any(axis=-1).sum())}"
    )


if __name__ == "__main__":
    main()
