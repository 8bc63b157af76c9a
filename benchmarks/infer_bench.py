"""``oms infer`` throughput vs a bare ONNX Runtime loop on the same model.

A session of the simulated studio (fixed seed) is recorded to a temporary folder
(``--cameras`` cameras of the paper's rig, frames downscaled by ``--downscale``, lossless
encoding), then timed on the same model with the same thread count, ``--repeats`` times,
alternating (medians are reported, with the pairwise ratios):

* ``oms infer`` as the operator runs it (``global_server.cli.main``: model load, the
  session's background, reading and decoding every frame, crops, locking on at each
  chunk's start, triangulation, the checkpoint, the NPZ and the anipose CSV);
* the baseline: a bare loop of ``InferenceSession.run``, one batch of ``--cameras``
  preprocessed crops (in memory) per trigger index: one crop per camera frame.

Frames/s = camera frames (trigger indices x cameras) per second of wall time; the ratio
is ``oms infer`` over the bare loop. ``oms infer`` runs a different number of crops than
one a frame (none for a view that cannot see the animal, two batches while locking on),
so its batches are counted and a second bare loop runs exactly those: its share of
``oms infer``'s time is the model's, the rest is everything else. The model is the
shipped demo model when it is there, else the demo architecture exported with random
weights (the same cost).

    .venv/bin/python benchmarks/infer_bench.py [--cameras 8] [--frames 64] [--downscale 2]
        [--threads 1] [--repeats 3]
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import numpy as np

from acquisition.studio.recorded_session import record_simulated_session
from acquisition.studio.render import scaled_rig
from acquisition.studio.scene import simulate_scene
from global_server import cli
from inference.geometry import studio_rig
from inference.model import DEMO_MODEL_PATH, PoseModel
from inference.offline import load_npz

SEED = 2020


def demo_model(folder: pathlib.Path) -> pathlib.Path:
    if DEMO_MODEL_PATH.is_file():
        return DEMO_MODEL_PATH
    import torch

    from inference.model.export import export_onnx
    from inference.model.networks import PoseMachine, demo_config

    torch.manual_seed(SEED)
    path = folder / "demo-architecture-random.onnx"
    export_onnx(PoseMachine(demo_config()), path, crop_scale=1.3)
    return path


def bare_loop(model_path: pathlib.Path, batches: list[int], threads: int) -> float:
    """Seconds for one run per entry of ``batches`` (its batch size) of preprocessed crops."""
    model = PoseModel.load(model_path, threads=threads)
    s = model.input_size
    rng = np.random.default_rng(SEED)
    crops = model.preprocess(rng.integers(0, 256, (max(batches), s, s, 3), dtype=np.uint8))
    model.session.run(None, {"image": crops[: batches[0]]})  # warm-up
    t0 = time.perf_counter()
    for n in batches:
        model.session.run(None, {"image": crops[:n]})
    return time.perf_counter() - t0


def count_batches(batches: list[int]) -> None:
    """Record the batch size of every model run (instrumentation of this benchmark only)."""
    original = PoseModel.heatmaps

    def heatmaps(self, crops):
        batches.append(len(crops))
        return original(self, crops)

    PoseModel.heatmaps = heatmaps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--downscale", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--chunk-size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="oms-infer-bench-") as tmp:
        root = pathlib.Path(tmp)
        rig = scaled_rig(studio_rig(args.cameras), args.downscale)
        t0 = time.perf_counter()
        session = record_simulated_session(
            root / "session", simulate_scene(args.frames, seed=SEED), rig
        )
        print(f"recorded {args.frames} trigger indices x {args.cameras} cameras "
              f"({rig[0].size[0]}x{rig[0].size[1]}) in {time.perf_counter() - t0:.1f} s")  # fmt: skip
        rig.save(root / "calibration.toml")
        model = demo_model(root)
        print(f"model: {model.name}, {args.threads} thread(s)")
        infer_times, bare_times, same_times = [], [], []
        for repeat in range(args.repeats):  # alternated, so that load on a shared machine hits both
            out = root / f"poses-{repeat}.npz"
            batches: list[int] = []
            count_batches(batches)
            t0 = time.perf_counter()
            status = cli.main(["infer", str(session), "--model", str(model), "--calibration",
                               str(root / "calibration.toml"), "-o", str(out), "--csv", str(root / f"poses-{repeat}.csv"),
                               "--threads", str(args.threads), "--chunk-size", str(args.chunk_size), "--quiet"])  # fmt: skip
            infer_times.append(time.perf_counter() - t0)
            if status != 0:
                raise SystemExit(f"oms infer failed with status {status}")
            poses = load_npz(out)
            bare_times.append(bare_loop(model, [args.cameras] * args.frames, args.threads))
            same_times.append(bare_loop(model, batches, args.threads))
    infer_s, bare_s, same_work_s = (
        float(np.median(x)) for x in (infer_times, bare_times, same_times)
    )
    frames = args.frames * args.cameras
    infer_fps, bare_fps = frames / infer_s, frames / bare_s
    fitted = float(np.isfinite(poses.points3d).all(axis=-1).mean())
    print(f"medians of {args.repeats} alternating runs; oms infer {', '.join(f'{x:.2f}' for x in infer_times)} s, "
          f"bare {', '.join(f'{x:.2f}' for x in bare_times)} s")  # fmt: skip
    print(f"oms infer:      {infer_fps:8.1f} frames/s ({infer_s:.2f} s; {fitted:.0%} of landmarks fitted; "
          f"{len(batches)} batches, {sum(batches)} crops)")  # fmt: skip
    print(
        f"bare ORT loop:  {bare_fps:8.1f} frames/s ({bare_s:.2f} s; {args.frames} batches of {args.cameras})"
    )
    print(f"ratio oms infer / bare loop: {infer_fps / bare_fps:.2f} "
          f"(pairwise {', '.join(f'{b / i:.2f}' for i, b in zip(infer_times, bare_times, strict=True))})")  # fmt: skip
    print(f"bare ORT loop over oms infer's own batches: {same_work_s:.2f} s, "
          f"{same_work_s / infer_s:.2f} of oms infer's time (the rest is reading, crops, triangulation, start-up)")  # fmt: skip


if __name__ == "__main__":
    main()
