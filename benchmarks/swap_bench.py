"""Left/right swaps: median 3D error with 30 % of the views swapped, resolved vs ignored.

The issue's case: 8 views of the paper's studio, 2 px noise, left and right exchanged
(every symmetric pair) in ceil(0.3 * 8) = 3 views per frame. Reports the median error
over all landmarks and over the paired ones, and the ratio to the unswapped case.

    .venv/bin/python benchmarks/swap_bench.py [--frames 2000] [--views 8]
"""

from __future__ import annotations

import argparse

import numpy as np

from inference.geometry import studio_rig, triangulate
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation_synthetic import synthetic_detections

SEED = 2020
PAIRED = np.array(sorted({j for pair in MACAQUE.symmetric_pairs for j in pair}))


def median_mm(points3d: np.ndarray, truth: np.ndarray, landmarks: np.ndarray | None = None) -> float:
    errors = np.linalg.norm(points3d - truth, axis=-1)
    if landmarks is not None:
        errors = errors[:, landmarks]
    return float(np.nanmedian(errors) * 1000.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--views", type=int, default=8)
    args = parser.parse_args()
    rig = studio_rig(args.views)
    clean = synthetic_detections(rig, args.frames, seed=SEED, noise_px=2.0)
    swapped = synthetic_detections(rig, args.frames, seed=SEED, noise_px=2.0, swap_fraction=0.3)
    cases = {
        "unswapped": (clean, True),
        "30 % swapped, resolved": (swapped, True),
        "30 % swapped, resolution off": (swapped, False),
    }
    print(f"seed {SEED}, {args.frames} frames, {args.views} views, 2 px noise")
    print(f"{'case':32s} {'all mm':>8s} {'paired mm':>10s} {'ratio all':>10s} {'ratio paired':>13s}")
    reference: tuple[float, float] | None = None
    for name, (data, resolve) in cases.items():
        result = triangulate(data.points2d, rig, skeleton=MACAQUE if resolve else None)
        errors = (median_mm(result.points3d, data.points3d), median_mm(result.points3d, data.points3d, PAIRED))
        reference = reference or errors
        print(
            f"{name:32s} {errors[0]:8.2f} {errors[1]:10.2f} "
            f"{errors[0] / reference[0]:10.2f} {errors[1] / reference[1]:13.2f}"
        )


if __name__ == "__main__":
    main()
