"""Local-server benchmark: sim cameras (pattern mode, 1280×1024 Mono8, 30 Hz real-time
bus) through the HostRecorder to the ring buffer on this machine's disk.

    .venv/bin/python benchmarks/local_server_bench.py [--seconds 60] [--cameras 1 2 4 8]
        [--encodings raw jpeg] [--volume /var/tmp/oms-bench]

For each encoding, the camera counts are tried in order until one loses a frame:
  - zero loss: every pulse filed and committed at every camera, nothing dropped, no
    camera-side buffer overrun (the sim camera's ``lost_no_buffer``);
  - CPU per camera: this process's CPU time (user + system) / run time / cameras;
  - grab-to-committed latency p50/p99 (host receive to the writer's commit);
  - live-tap latency p50/p99 (host receive to the frame's publication in the tap, read
    back by a ``LiveTapReader``).
JPEG frames/s per core against a bare ``cv2.imencode`` loop on the same pattern frame
(frames per CPU-second), in the same run (goal >= 0.9), two ways: the daemon's
encode-and-write path alone (``WritePool`` -> ring, checksum and write included) fed as
fast as it takes frames, and the whole recording process (sim cameras, grab copies, live
tap and its reader included: a lower bound, since the simulator's cost is in it).

The ring is in ring mode (256 MiB a camera, overwriting) so a long run needs no archive.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import tempfile
import time
import uuid

import cv2
import numpy as np

from acquisition.cameras.sim import SimBackend
from acquisition.livetap import LiveTapReader
from acquisition.local_server.host_recorder import HostRecorder
from acquisition.rig_model import Encoding, StorageMode
from acquisition.rigfile import load_rig_file
from acquisition.storage import RingConfig
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

SEED = 0
RATE_HZ = 30.0


def write_rig(folder: pathlib.Path, n: int, encoding: str) -> pathlib.Path:
    cams = "\n".join(f'[[camera]]\nname = "cam_{i + 1}"\nserial = "SIM-{i + 1:04d}"\nhost = "bench"\n'
                     for i in range(n))
    quality = "jpeg_quality = 90\n" if encoding == "jpeg" else ""
    path = folder / "rig.toml"
    path.write_text(f"""
[defaults.camera]
backend = "sim"
exposure_us = 2000.0
n_buffers = 32

[[host]]
name = "bench"
address = "127.0.0.1"

{cams}
[trigger]
device = "sim"
host = "bench"
rate_hz = {RATE_HZ}

[storage]
volume = "{folder}"
mode = "ring"
encoding = "{encoding}"
{quality}
[endpoints]
control = "tcp://127.0.0.1:5550"
telemetry = "tcp://127.0.0.1:5551"
pose_stream = "tcp://127.0.0.1:5552"
""")
    return path


def run_once(volume: pathlib.Path, n: int, encoding: str, seconds: float) -> dict:
    folder = pathlib.Path(tempfile.mkdtemp(prefix=f"oms-bench-{encoding}-{n}-", dir=volume))
    try:
        rig = load_rig_file(write_rig(folder, n, encoding))
        bus = SimulatedTriggerBus()
        backend = SimBackend(n, bus=bus, clock_seed=SEED)
        ring = RingConfig(mode=StorageMode.RING, encoding=Encoding(encoding), jpeg_quality=90,
                          ring_bytes=256 << 20, index_entries=1 << 14)
        prefix = f"bench{os.getpid()}"
        recorder = HostRecorder(rig, "bench", backend, folder / "session", pulses=bus, ring=ring,
                                live_tap_prefix=prefix, buffers_per_camera=32)
        tap_latency: list[int] = []
        try:
            reader = LiveTapReader(prefix, rig.camera_names)
            recorder.arm()
            bus.configure(TriggerConfig(rate_hz=RATE_HZ))
            bus.arm()
            pulses = int(seconds * RATE_HZ)
            cpu0, t0 = os.times(), time.perf_counter()
            bus.start(pulses)
            seen = dict.fromkeys(rig.camera_names, -1)
            while bus.status().state.value == "running":
                for name in rig.camera_names:  # sample the tap like a live-pose worker would
                    frame = reader.newest(name)
                    if frame is not None and frame.trigger_index != seen[name]:
                        seen[name] = frame.trigger_index
                        tap_latency.append(frame.published_ns - frame.host_receive_ns)
                time.sleep(0.005)
            time.sleep(0.5)  # the last frames reach the host
            recorder.stop(pulses_emitted=pulses)
            cpu1, t1 = os.times(), time.perf_counter()
            reader.close()
            status = recorder.status()
            counters = [g.camera.device_counters() for g in recorder.grabbers.values() if g.camera is not None]
        finally:
            recorder.close()
            backend.close()
            bus.close()
        cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
        committed = sum(s.committed for s in status)
        latencies = np.concatenate([np.fromiter(recorder.pool.stats[s.camera].latency_ns, np.int64) for s in status])
        lost = sum(s.dropped for s in status) + sum(c.lost_no_buffer for c in counters) + sum(
            pulses - s.committed for s in status)
        return {
            "cameras": n, "encoding": encoding, "seconds": round(t1 - t0, 1), "pulses": pulses,
            "committed": committed, "lost": int(lost), "zero_loss": lost == 0,
            "cpu_per_camera_percent": round(100 * cpu_s / (t1 - t0) / n, 1),
            "frames_per_cpu_s": round(committed / cpu_s, 1) if cpu_s else None,
            "commit_latency_ms": {"p50": p(latencies, 50), "p99": p(latencies, 99)},
            "tap_latency_ms": {"p50": p(np.array(tap_latency), 50), "p99": p(np.array(tap_latency), 99),
                               "samples": len(tap_latency)},
        }
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def p(values, q: float) -> float | None:
    """Percentile ``q`` of nanosecond values, in ms."""
    return float(np.percentile(values, q) / 1e6) if len(values) else None


def bare_jpeg_per_cpu_s(seconds: float = 3.0) -> float:
    """A bare cv2.imencode loop on the sim pattern frame: frames per CPU-second."""
    from acquisition.cameras.frame_source import PatternSource

    image = np.ascontiguousarray(PatternSource(1280, 1024).frame(0, 0))  # the frame the cameras send
    cpu0, t0, n = os.times(), time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        n += 1
    cpu1 = os.times()
    return n / ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system))


def pool_jpeg_per_cpu_s(volume: pathlib.Path, frames: int = 600, threads: int = 2) -> float:
    """The daemon's encode-and-write path alone (WritePool -> CameraWriter, JPEG q90, with its
    checksum and ring write), fed as fast as it takes frames: committed frames per CPU-second."""
    from acquisition.cameras.frame_source import PatternSource
    from acquisition.local_server.write_pool import BufferPool, FrameJob, WritePool
    from acquisition.storage import CameraWriter, FrameMeta

    folder = pathlib.Path(tempfile.mkdtemp(prefix="oms-bench-pool-", dir=volume))
    image = PatternSource(1280, 1024).frame(0, 0)
    ring = RingConfig(mode=StorageMode.RING, encoding=Encoding.JPEG, jpeg_quality=90, ring_bytes=256 << 20,
                      index_entries=1 << 14)
    writer = CameraWriter.create(folder, "cam_1", uuid.uuid4(), ring)
    buffers = BufferPool(image.shape, 16)
    pool = WritePool({"cam_1": writer}, threads=threads)
    try:
        cpu0 = os.times()
        for i in range(frames):
            while (buffer := buffers.take()) is None:
                time.sleep(0.0005)
            buffer[...] = image
            meta = FrameMeta("cam_1", i, i + 1, None, time.monotonic_ns(), 1280, 1024, "Mono8", 1280)
            pool.submit(FrameJob(meta, buffer, buffers))
        pool.drain(60)
        cpu1 = os.times()
    finally:
        pool.close()
        writer.close()
        shutil.rmtree(folder, ignore_errors=True)
    return frames / ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--cameras", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--encodings", nargs="+", default=["raw", "jpeg"], choices=["raw", "jpeg"])
    parser.add_argument("--volume", type=pathlib.Path, default=pathlib.Path("/var/tmp/oms-bench"))
    args = parser.parse_args()
    args.volume.mkdir(parents=True, exist_ok=True)
    cv2.setNumThreads(1)
    results = {"cpu_count": os.cpu_count(), "load_avg_at_start": os.getloadavg(), "runs": []}
    for encoding in args.encodings:
        best = None
        for n in args.cameras:
            r = run_once(args.volume, n, encoding, args.seconds)
            print(json.dumps(r), flush=True)
            results["runs"].append(r)
            if not r["zero_loss"]:
                break
            best = n
        results[f"largest_zero_loss_{encoding}"] = best
    bare = bare_jpeg_per_cpu_s()
    results["bare_jpeg_frames_per_cpu_s"] = round(bare, 1)
    through_pool = pool_jpeg_per_cpu_s(args.volume)
    results["pool_jpeg_frames_per_cpu_s"] = round(through_pool, 1)
    results["jpeg_ratio_pool_over_bare"] = round(through_pool / bare, 3)
    jpeg = [r for r in results["runs"] if r["encoding"] == "jpeg" and r["frames_per_cpu_s"]]
    if jpeg:
        best_jpeg = max(r["frames_per_cpu_s"] for r in jpeg)
        results["daemon_jpeg_frames_per_cpu_s"] = best_jpeg
        results["jpeg_ratio_process_over_bare"] = round(best_jpeg / bare, 3)
    print(json.dumps({k: v for k, v in results.items() if k != "runs"}, indent=1))


if __name__ == "__main__":
    main()
