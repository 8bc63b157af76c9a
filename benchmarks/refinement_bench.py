"""Sequence refinement vs per-frame RANSAC triangulation on a synthetic macaque.

A smooth random walk of a macaque-sized skeleton with fixed bone lengths is seen by
``studio_rig(8)``; every detection gets 3 px Gaussian noise and 10 % of them are
outliers, displaced 20-300 px in a random direction (near misses, a neighbouring limb,
and far off). The baseline is ``inference.geometry.triangulation.triangulate`` (per-frame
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

import numpy as np

from inference.geometry.causal_refine import CausalRefiner
from inference.geometry.limbs import limb_length_spread, median_limb_lengths
from inference.geometry.refine import refine_sequence
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import triangulate

N_VIEWS = 8
NOISE_PX = 3.0
OUTLIER_FRACTION = 0.10
OUTLIER_OFFSET_PX = (20.0, 300.0)
RATE_HZ = 30.0
# Bone lengths (metres) in MACAQUE.edges order, and each child's rest direction
# (animal facing +x, on all fours).
BONE_LENGTHS = np.array([0.10, 0.07, 0.08, 0.30, 0.08, 0.30, 0.35, 0.25, 0.25, 0.25, 0.25, 0.40])
REST_DIRECTIONS = {
    1: (0.6, 0.0, 0.8), 0: (1.0, 0.0, -0.3), 3: (0.0, -1.0, -0.3), 4: (0.2, 0.0, -1.0),
    5: (0.0, 1.0, -0.3), 6: (0.2, 0.0, -1.0), 7: (-1.0, 0.0, 0.0), 8: (0.1, -0.3, -1.0),
    9: (-0.1, 0.0, -1.0), 10: (0.1, 0.3, -1.0), 11: (-0.1, 0.0, -1.0), 12: (-1.0, 0.0, 0.3),
}  # fmt: skip
CAUSAL_SETTINGS = ((0, 8), (2, 10), (5, 15))  # (lag_frames, window_frames)


def smooth_noise(rng: np.random.Generator, n: int, dim: int, sigma_frames: float) -> np.ndarray:
    """(n, dim) unit-variance noise, Gaussian-smoothed over time."""
    half = int(3 * sigma_frames)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_frames) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))
    white = rng.normal(size=(n + 2 * half, dim))
    return np.stack([np.convolve(white[:, d], kernel, mode="valid") for d in range(dim)], axis=1)


def macaque_motion(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    """(F, J, 3) a smooth random walk (~0.5 m/s) of the skeleton, fixed bone lengths."""
    points = np.zeros((n_frames, MACAQUE.n_landmarks, 3))
    points[:, MACAQUE.root] = [0.0, 0.0, 0.75] + smooth_noise(rng, n_frames, 3, 20) * [0.3, 0.3, 0.05]
    yaw = np.cumsum(smooth_noise(rng, n_frames, 1, 8)[:, 0]) * 0.02
    for (parent, child), length in zip(MACAQUE.edges, BONE_LENGTHS, strict=True):
        rest = np.array(REST_DIRECTIONS[child]) / np.linalg.norm(REST_DIRECTIONS[child])
        d = rest + 0.25 * smooth_noise(rng, n_frames, 3, 6)
        c, s = np.cos(yaw), np.sin(yaw)
        d = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
        points[:, child] = points[:, parent] + length * d / np.linalg.norm(d, axis=1, keepdims=True)
    return points


def observe(rig: Rig, truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(F, V, J, 2) noisy distorted-pixel detections with outliers."""
    points2d = np.moveaxis(rig.project(truth), 0, 1)
    points2d = points2d + rng.normal(scale=NOISE_PX, size=points2d.shape)
    outliers = rng.random(points2d.shape[:3]) < OUTLIER_FRACTION
    angle = rng.uniform(0.0, 2.0 * np.pi, outliers.sum())
    radius = rng.uniform(*OUTLIER_OFFSET_PX, outliers.sum())
    points2d[outliers] += np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    return points2d


@dataclass(frozen=True)
class Row:
    method: str
    points3d: np.ndarray
    seconds: float


def run_causal(points2d: np.ndarray, rig: Rig, initial, lag: int, window: int) -> np.ndarray:
    refiner = CausalRefiner(rig, lag_frames=lag, window_frames=window)
    fitted = initial.relabel(points2d)
    out = []
    for f in range(points2d.shape[0]):
        frame = refiner.push(fitted[f], initial.points3d[f], inliers=initial.inliers[f])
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
    truth = macaque_motion(rng, args.frames)
    points2d = observe(rig, truth, rng)

    triangulate(points2d[:2], rig)  # compile the kernel outside the timing
    t0 = time.perf_counter()
    initial = triangulate(points2d, rig)
    rows = [Row("per-frame RANSAC (triangulate)", initial.points3d, time.perf_counter() - t0)]
    t0 = time.perf_counter()
    # Both refiners see the detections as triangulation fitted them (swaps resolved).
    offline = refine_sequence(initial.relabel(points2d), rig, initial)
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
        limb_error = np.nanmax(np.abs(median_limb_lengths(row.points3d) - BONE_LENGTHS)) * 1e3
        cut = 1.0 - error / baseline
        print(
            f"{row.method:34s} {error * 1e3:13.2f} {cut:6.0%} {np.nanmax(spread):12.2f} "
            f"{np.nanmean(spread):13.2f} {limb_error:11.2f} {row.seconds / n_frames * 1e3:9.2f}"
        )
    missing = int(np.isnan(rows[0].points3d).any(axis=-1).sum())
    print(f"RANSAC left {missing} of {n_frames * MACAQUE.n_landmarks} landmarks NaN; "
          f"refinement left {int(np.isnan(offline.points3d).any(axis=-1).sum())}")


if __name__ == "__main__":
    main()
