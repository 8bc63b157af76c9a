"""Frames per second of the studio renderer, one core, 1280x1024.

Renders ``FRAMES`` consecutive frames of a fixed-seed scene from three fixed cameras of
the generated studio rig, and from the camera that sees the animal largest (close-up), for Mono8/RGB8, one and two animals, pinhole and fisheye.
Per-camera precomputation (pixel rays, background, noise bank) is done before timing
and reported apart. Run: ``.venv/bin/python benchmarks/render_bench.py``.
"""

from __future__ import annotations

import os
import time

# One core: keep BLAS/OpenCV from spreading the work.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from acquisition.studio.render import StudioRenderer
from acquisition.studio.scene import simulate_scene
from inference.geometry.studio_rig import studio_rig

SEED = 7
FRAMES = 60
CAMERAS = (0, 20, 40)  # lower ring, lower ring far side, upper ring


def closest_view(scene, rig) -> int:
    """The camera that sees the first animal largest (whole, mid-sequence): the close-up case."""
    width, height = rig[0].size
    points = rig.project(scene.points3d[scene.n_frames // 2, 0])  # (V, J, 2)
    whole = np.all((points >= 0) & (points < [width, height]), axis=(1, 2))
    extent = np.where(whole, np.ptp(np.nan_to_num(points), axis=1).prod(axis=-1), -1.0)
    return int(np.argmax(extent))


def bench(pixel_format: str, animals: int, fisheye: bool, near: bool) -> tuple[float, float, float]:
    rig = studio_rig(62, fisheye=fisheye)
    scene = simulate_scene(FRAMES, n_animals=animals, seed=SEED)
    cameras = (closest_view(scene, rig),) if near else CAMERAS
    renderer = StudioRenderer(
        rig, scene.enclosure, pixel_format=pixel_format, noise_seed=SEED, cache_cameras=len(cameras)
    )
    started = time.perf_counter()
    for v in cameras:
        renderer.view(v)
    precompute_s = (time.perf_counter() - started) / len(cameras)
    covered = []
    started = time.perf_counter()
    for v in cameras:
        for f in range(FRAMES):
            renderer.render(scene, v, f)
    elapsed = time.perf_counter() - started
    for v in cameras:
        covered.append(np.mean(renderer.animal_mask(scene, v, FRAMES // 2) >= 0))
    return len(cameras) * FRAMES / elapsed, precompute_s, float(np.mean(covered))


def main() -> None:
    cv2.setNumThreads(1)
    print(
        f"{'format':<7} {'animals':>7} {'lens':<8} {'views':<8} {'frames/s':>9} "
        f"{'precompute s/camera':>20} {'animal px %':>12}"
    )
    for pixel_format in ("Mono8", "RGB8"):
        for animals in (1, 2):
            for fisheye in (False, True):
                for near in (False, True):
                    fps, pre, covered = bench(pixel_format, animals, fisheye, near)
                    lens = "fisheye" if fisheye else "pinhole"
                    views = "close-up" if near else "3 fixed"
                    print(
                        f"{pixel_format:<7} {animals:>7} {lens:<8} {views:<8} {fps:>9.1f} "
                        f"{pre:>20.2f} {100 * covered:>12.2f}"
                    )


if __name__ == "__main__":
    main()
