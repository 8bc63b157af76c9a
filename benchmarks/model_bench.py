"""ONNX Runtime CPU time per crop of the demo pose model and the faithful 6-stage CPM.

For each model and 1 and 2 intra-op threads: the median wall time of ``RUNS`` runs of
one crop (batch 1) and of a batch of 8 (per crop), after warm-up runs. The faithful CPM
is exported here with random weights (timing does not depend on them; it is never
trained or shipped), and its ONNX Runtime output is compared with torch's on one crop.
Also reported: the demo model's share of a 2-core CPU at the demo's rate (8 cameras of
the simulated studio at 30 Hz, one crop per camera per frame). Needs the ``train`` extra.

Run: ``.venv/bin/python benchmarks/model_bench.py [DEMO.onnx] [--faithful-runs N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from inference.model import DEMO_MODEL_PATH
from inference.model.export import export_onnx, torch_vs_onnxruntime
from inference.model.networks import PoseMachine, count_cost, faithful_cpm_config
from inference.model.runtime import PoseModel

SEED = 0
DEMO_CAMERAS, DEMO_RATE_HZ = 8, 30.0


def time_per_crop(path: Path, threads: int, batch: int, runs: int) -> float:
    model = PoseModel.load(path, threads=threads)
    s = model.input_size
    crops = np.random.default_rng(SEED).integers(0, 256, (batch, s, s, 3), dtype=np.uint8)
    model.predict_crops(crops)  # warm-up: ORT allocates and picks kernels on the first runs
    model.predict_crops(crops)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        model.predict_crops(crops)
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo", nargs="?", type=Path, default=DEMO_MODEL_PATH)
    parser.add_argument("--faithful-runs", type=int, default=2)
    parser.add_argument("--demo-runs", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    demo = PoseModel.load(args.demo)
    print(
        f"demo model {args.demo}: {demo.input_size} px, "
        f"{demo.contract.metadata.get('gflop_per_crop')} GFLOP, "
        f"{demo.contract.metadata.get('parameters')} parameters"
    )
    results = {}
    for threads in (1, 2):
        for batch in (1, 8):
            ms = 1e3 * time_per_crop(args.demo, threads, batch, args.demo_runs)
            results[("demo", threads, batch)] = ms
            print(f"  demo   threads={threads} batch={batch}: {ms:7.2f} ms/crop")
    with tempfile.TemporaryDirectory() as tmp:
        config = faithful_cpm_config()
        gflop, params = count_cost(config)
        print(
            f"faithful CPM: {config.input_size} px, 6 stages, {gflop:.1f} GFLOP, {params / 1e6:.2f} M parameters"
        )
        torch.manual_seed(SEED)
        net = PoseMachine(config).eval()
        path = Path(tmp) / "cpm.onnx"
        t = time.perf_counter()
        export_onnx(net, path, crop_scale=1.3)
        print(
            f"  exported and checked with onnx.checker in {time.perf_counter() - t:.1f} s "
            f"({path.stat().st_size / 1e6:.0f} MB)"
        )
        image = np.random.default_rng(SEED).normal(size=(1, 3, 368, 368)).astype(np.float32)
        print(
            f"  ONNX Runtime vs torch, max |diff| of the last stage's maps: "
            f"{torch_vs_onnxruntime(net, path, image):.2e}"
        )
        for threads in (1, 2):
            s = time_per_crop(path, threads, 1, args.faithful_runs)
            results[("faithful", threads, 1)] = s * 1e3
            print(
                f"  faithful threads={threads} batch=1: {s * 1e3:7.0f} ms/crop ({gflop / s:.0f} GFLOP/s)"
            )
    demand = DEMO_CAMERAS * DEMO_RATE_HZ
    for threads in (1, 2):
        ms = results[("demo", threads, 8)]
        share = demand * ms / 1e3 * threads / 2.0
        print(
            f"demo at {DEMO_CAMERAS} cameras x {DEMO_RATE_HZ:g} Hz = {demand:.0f} crops/s, "
            f"{threads} thread(s), batch 8: {share:.0%} of a 2-core CPU"
        )
    print(
        f"faithful CPM vs demo, 1 thread, per crop: "
        f"{results[('faithful', 1, 1)] / results[('demo', 1, 1)]:.0f}x"
    )


if __name__ == "__main__":
    main()
