"""Live pose: worker throughput against a bare ONNX Runtime loop, and pulse-to-pose latency.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/live_pose_bench.py [--model M.onnx]
        [--cameras 8] [--threads 1] [--iterations 30] [--rate-hz 5] [--seconds 20]

1. Throughput. A live tap of ``--cameras`` rendered studio views (640 x 512, fixed seed),
   the worker's own per-trigger-index path (``PoseWorker.process``: tap frames -> crops
   around the animal -> one batch through ONNX Runtime -> peaks -> a detections message
   on a socket) against ``session.run`` alone on a ready input of the same batch size,
   model and threads. Both are timed in alternating rounds; the figure is views per
   second and their ratio (goal >= 0.85).
2. Latency. Real processes on loopback: a simulated host's live tap publishing at
   ``--rate-hz`` (exposure and GigE transfer modelled: 2 ms + the frame's bytes at 1 Gbit/s),
   ``oms pose-worker`` and ``oms pose-server`` (``--timings``), and a subscriber here.
   Pulse edge to pose received, p50/p99, with its breakdown.

Without ``--model`` the shipped demo model is used, or, where it is not there, an
untrained network of the demo architecture (same cost) exported with the ``train`` extra.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import zmq

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from acquisition.livetap import LiveTapReader  # noqa: E402
from acquisition.studio import simulate_scene  # noqa: E402
from acquisition.studio.render import scaled_rig  # noqa: E402
from inference.geometry import studio_rig  # noqa: E402
from inference.geometry.calibration_file import save_calibration  # noqa: E402
from inference.model import DEMO_MODEL_PATH  # noqa: E402
from inference.model.contract import INPUT_NAME  # noqa: E402
from inference.workers import PoseWorker, WorkerConfig, estimate_from_pose  # noqa: E402
from inference.workers.sim_tap import SimTap, render_frames  # noqa: E402

SEED = 7
DOWNSCALE = 2  # 640 x 512 frames


def demo_architecture_model(folder: pathlib.Path) -> pathlib.Path:
    import torch

    from inference.model.export import export_onnx
    from inference.model.networks import PoseMachine, demo_config

    torch.manual_seed(SEED)
    path = folder / "demo-architecture-untrained.onnx"
    export_onnx(PoseMachine(demo_config()), path, crop_scale=1.3)
    return path


def percentiles(values) -> str:
    values = np.asarray(values, dtype=float) / 1e6
    return f"p50 {np.percentile(values, 50):7.2f} ms   p99 {np.percentile(values, 99):7.2f} ms"


def throughput(
    model: pathlib.Path, n_cameras: int, threads: int, iterations: int, tmp: pathlib.Path
) -> None:
    rig = scaled_rig(studio_rig(n_cameras), DOWNSCALE)
    scene = simulate_scene(8, seed=SEED)
    frames = render_frames(rig, 8, SEED)
    prefix = f"bench{os.getpid()}"
    tap = SimTap(frames, rig.names, prefix, directory=str(tmp))
    endpoint = f"ipc://{tmp}/bench-detections"
    context = zmq.Context.instance()
    pull = context.socket(zmq.PULL)
    pull.bind(endpoint)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            if pull.poll(50):
                pull.recv()

    drainer = threading.Thread(target=drain)
    drainer.start()
    config = WorkerConfig(host="bench", cameras=tuple(rig), model_path=model, detections_endpoint=endpoint,
                          tap_prefix=prefix, tap_directory=str(tmp), threads=threads)  # fmt: skip
    worker = PoseWorker(config)
    reader = LiveTapReader(prefix, rig.names, directory=str(tmp))
    try:
        for k in range(8):  # every scene frame in the tap (8 slots)
            for writer, image in zip(tap.writers, frames[k], strict=True):
                writer.publish(k, image, pixel_format="Mono8", width=tap.width, height=tap.height,
                               stride=tap.width, host_receive_ns=time.monotonic_ns())  # fmt: skip
        batch = []
        for k in range(8):
            worker._estimate = estimate_from_pose(
                scene.points3d[k, 0], k
            )  # tracking: the last pose
            batch.append(len(worker.process(k, reader.gather(k, timeout_s=0.1)).views))
        n = int(np.median(batch))
        size = worker.model.input_size
        x = np.random.default_rng(SEED).standard_normal((n, 3, size, size)).astype(np.float32)
        session = worker.model.session
        worker_rate, bare_rate = [], []
        for _ in range(3):  # alternating rounds
            t0 = time.perf_counter()
            views = 0
            for i in range(iterations):
                k = i % 8
                worker._estimate = estimate_from_pose(scene.points3d[k, 0], k)
                views += len(worker.process(k, reader.gather(k, timeout_s=0.1)).views)
            worker_rate.append(views / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for _ in range(iterations):
                session.run(None, {INPUT_NAME: x})
            bare_rate.append(n * iterations / (time.perf_counter() - t0))
        w, b = statistics.median(worker_rate), statistics.median(bare_rate)
        print(f"throughput: model {model.name} ({size} px), {n_cameras} cameras 640x512 Mono8, "
              f"batch {n} (median views with a crop), {threads} thread(s), {worker.provider}")  # fmt: skip
        print(f"  worker (tap -> crops -> ORT -> peaks -> message): {w:8.1f} views/s")
        print(f"  bare ONNX Runtime loop, same batch:                {b:8.1f} views/s")
        print(f"  ratio: {w / b:.3f} (goal >= 0.85)")
    finally:
        reader.close()
        worker.close()
        tap.close()
        stop.set()
        drainer.join()
        pull.close()


def latency(
    model: pathlib.Path,
    n_cameras: int,
    threads: int,
    rate_hz: float,
    seconds: float,
    tmp: pathlib.Path,
) -> None:
    from inference.stream import PoseSubscriber

    rig = scaled_rig(studio_rig(n_cameras), DOWNSCALE)
    save_calibration(list(rig), tmp / "calibration.toml")
    sys.path.insert(0, str(REPO / "tests"))
    from live_pose_helpers import write_rig

    pose_stream = f"ipc://{tmp}/pose"
    rig_path = write_rig(tmp, {"bench": rig.names}, rig, pose_stream)
    timings = tmp / "timings.jsonl"
    env = os.environ | {"PYTHONPATH": str(REPO)}
    epoch = time.time_ns() + int(8e9)  # pulse 0 after every process has started
    period_ns = int(1e9 / rate_hz)
    cmds = [
        ["-m", "global_server.cli", "pose-server", "--rig", str(rig_path), "--timings", str(timings)],
        ["-m", "inference.workers.sim_tap", "--calibration", str(tmp / "calibration.toml"), "--prefix", "bench",
         "--cameras", ",".join(rig.names), "--directory", str(tmp), "--rate-hz", str(rate_hz), "--frames", "8",
         "--seed", str(SEED), "--epoch-wall-ns", str(epoch)],
        ["-m", "global_server.cli", "pose-worker", "--rig", str(rig_path), "--host", "bench", "--model", str(model),
         "--tap-dir", str(tmp), "--threads", str(threads)],
    ]  # fmt: skip
    procs = [
        subprocess.Popen([sys.executable, *c], cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
        for c in cmds
    ]
    received, positions = {}, {}
    subscriber = PoseSubscriber(pose_stream)
    try:
        end = time.monotonic() + (epoch - time.time_ns()) / 1e9 + seconds
        while time.monotonic() < end:
            try:
                pose = subscriber.receive(0.5)
            except TimeoutError:
                continue
            received[pose.trigger_index] = (pose.received_ns, pose.publish_time_ns)
            positions[pose.trigger_index] = pose.animals[0].positions if pose.animals else None
    finally:
        subscriber.close()
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        logs = [p.communicate(timeout=30)[1] for p in procs]
    rows = [
        t
        for t in map(json.loads, timings.read_text().splitlines())
        if t["trigger_index"] in received
    ]
    rows = rows[3:]  # the first poses wait for tracking to start
    if not rows:
        print("latency: no poses received;", *logs, sep="\n")
        return
    edge = {t["trigger_index"]: epoch + t["trigger_index"] * period_ns for t in rows}
    parts = {
        "exposure + transfer (modelled, + sim wake-up)": [
            t["receive_wall_ns"] - edge[t["trigger_index"]] for t in rows
        ],
        "live tap (first frame to all frames)": [t["tap_ns"] for t in rows],
        "crop": [t["crop_ns"] for t in rows],
        "model (preprocess, ORT, peaks)": [t["model_ns"] for t in rows],
        "detections in flight": [t["in_flight_ns"] for t in rows],
        "assembly wait": [t["assemble_ns"] for t in rows],
        "triangulation": [t["triangulate_ns"] for t in rows],
        "causal refiner": [t["refine_ns"] for t in rows],
        "publish to subscriber": [
            received[t["trigger_index"]][0] - received[t["trigger_index"]][1] for t in rows
        ],
    }
    total = [received[t["trigger_index"]][0] - edge[t["trigger_index"]] for t in rows]
    n_pulses = int(seconds * rate_hz)
    print(f"latency: {n_cameras} cameras, {rate_hz:g} Hz for {seconds:g} s: {len(received)} poses for "
          f"~{n_pulses} pulses (the others came before the worker attached, or were dropped: see its line below); {len(rows)} timed")  # fmt: skip
    print(f"  pulse edge -> pose received: {percentiles(total)}")
    for name, values in parts.items():
        print(f"    {name:38s} {percentiles(values)}")
    truth = simulate_scene(8, seed=SEED).points3d[:, 0]  # what the simulated tap renders, looped
    errors, known = [], []
    for t in rows:
        k = t["trigger_index"]
        if positions.get(k) is not None:
            distance = np.linalg.norm(positions[k] - truth[k % 8], axis=-1)
            known.append(np.isfinite(distance).mean())
            errors += list(distance[np.isfinite(distance)])
    if errors:
        print(f"  accuracy against the scene: median 3D error {np.median(errors) * 1000:.0f} mm, "
              f"p90 {np.percentile(errors, 90) * 1000:.0f} mm; {np.mean(known):.0%} of landmarks published")
    for log in logs:
        lines = [line for line in log.splitlines() if line.startswith("pose-")]
        if lines:
            print("  " + lines[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=pathlib.Path)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--rate-hz", type=float, default=5.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--skip-latency", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        tmp = pathlib.Path(folder)
        model = args.model or (
            DEMO_MODEL_PATH if DEMO_MODEL_PATH.is_file() else demo_architecture_model(tmp)
        )
        throughput(model, args.cameras, args.threads, args.iterations, tmp)
        if not args.skip_latency:
            latency(model, args.cameras, args.threads, args.rate_hz, args.seconds, tmp)


if __name__ == "__main__":
    main()
