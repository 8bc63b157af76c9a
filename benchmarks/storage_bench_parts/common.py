"""What every storage figure shares: the frame size and rate, the seed, the studio's frames
and a per-call cost."""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

SEED = 10
RATE = 330  # frames/s of one local server: 11 cameras at 30 Hz
W, H = 1280, 1024
FRAME_BYTES = W * H


def per_call_ms(fn, repeat: int, clock=time.process_time) -> float:
    """Mean cost of one call; CPU time by default (this machine's cores are shared, and
    CPU time is what a share of a core means)."""
    fn()
    started = clock()
    for _ in range(repeat):
        fn()
    return (clock() - started) / repeat * 1e3


def studio_frames(n: int) -> list[np.ndarray]:
    from acquisition.studio.frame_source import RenderedFrameSource
    from acquisition.studio.scene import simulate_scene
    from inference.geometry.studio_rig import studio_rig

    rig = studio_rig(62)
    scene = simulate_scene(max(n, 4), n_animals=1, seed=SEED)
    cameras = (0, 20, 40, 50)
    source = RenderedFrameSource(scene, rig, "Mono8", cache_cameras=len(cameras))
    return [np.ascontiguousarray(source.frame(cameras[i % len(cameras)], i)) for i in range(n)]

