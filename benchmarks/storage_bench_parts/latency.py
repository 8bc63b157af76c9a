"""Figures 5 and 6: commit-to-visible latency for a reader in another process (live tap,
ring buffer) and the live tap's publish cost."""

from __future__ import annotations

import multiprocessing
import os
import pathlib
import shutil
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from acquisition.livetap import LiveTapReader, LiveTapWriter
from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import (
    CameraReader,
    CameraWriter,
    FrameMeta,
    RecordKind,
    RingConfig,
    SessionWriter,
)
from acquisition.storage.session_folder import camera_folder
from storage_bench_parts.common import FRAME_BYTES, SEED, H, W, per_call_ms


# --- 5./6. latencies and live-tap cost -----------------------------------------------------
def _tap_writer(directory: str, n: int, period_s: float, ready) -> None:
    frame = np.random.default_rng(SEED).integers(0, 255, (H, W), np.uint8)
    with LiveTapWriter("bench", "cam", slot_bytes=FRAME_BYTES, n_slots=8, directory=directory) as tap:
        ready.send(True)
        ready.recv()
        next_at = time.monotonic()
        for k in range(n):
            next_at += period_s
            time.sleep(max(0.0, next_at - time.monotonic()))
            tap.publish(k, frame, pixel_format="Mono8", width=W, height=H, stride=W)
        ready.recv()


def bench_live_tap(n: int) -> None:
    directory = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    process = ctx.Process(target=_tap_writer, args=(directory, n, 1 / 100, child))
    process.start()
    parent.recv()
    reader = LiveTapReader("bench", ["cam"], directory=directory)
    parent.send(True)
    latencies = []
    for k in range(n):
        frame = reader.gather(k, timeout_s=1.0).get("cam")
        seen = time.monotonic_ns()
        if frame is not None:
            latencies.append((seen - frame.published_ns) / 1e6)
    parent.send(True)
    process.join()
    reader.close()
    lat = np.array(latencies)
    print(f"\n5a. live tap, commit-to-visible in another process ({lat.size} of {n} frames at 100 Hz)")
    print(f"   p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms  (goal p99 <= 1 ms)")
    frame = np.random.default_rng(SEED).integers(0, 255, (H, W), np.uint8)
    targets = [np.empty_like(frame) for _ in range(8)]  # as many destinations as the tap has slots
    rotation = iter(range(10**9))
    with LiveTapWriter("bench-cost", "cam", slot_bytes=FRAME_BYTES, n_slots=8, directory=directory) as tap:
        counter = iter(range(10**9))
        publish_ms = per_call_ms(lambda: tap.publish(next(counter), frame, pixel_format="Mono8", width=W,
                                                     height=H, stride=W), 300)
    copy_ms = per_call_ms(lambda: np.copyto(targets[next(rotation) % 8], frame), 300)
    print(f"6. live tap publish of a 1.31 MB frame (CPU time): {publish_ms:.3f} ms; bare memcpy into 8 rotating "
          f"buffers {copy_ms:.3f} ms; "
          f"ratio {publish_ms / copy_ms:.2f}")


def _ring_writer(session: str, n: int, period_s: float, pipe) -> None:
    frame = np.random.default_rng(SEED).integers(0, 255, (H, W), np.uint8)
    config = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW, ring_bytes=512 << 20, index_entries=1 << 12)
    with CameraWriter.open(pathlib.Path(session), "cam", config) as writer:
        pipe.send(True)
        pipe.recv()
        committed = []
        next_at = time.monotonic()
        for k in range(n):
            next_at += period_s
            time.sleep(max(0.0, next_at - time.monotonic()))
            committed.append(writer.write_frame(FrameMeta("cam", k, k, k, time.time_ns(), W, H, "Mono8", W),
                                                frame).committed_ns)
    pipe.send(committed)


def bench_ring_latency(folder: pathlib.Path, n: int) -> None:
    config = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW, ring_bytes=512 << 20, index_entries=1 << 12)
    SessionWriter.create(folder / "latency", ["cam"], config).close()
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    process = ctx.Process(target=_ring_writer, args=(str(folder / "latency"), n, 1 / 30, child))
    process.start()
    parent.recv()
    reader = CameraReader(camera_folder(folder / "latency", "cam"))
    parent.send(True)
    seen = []
    for k in range(n):
        record = reader.wait_for(k, 2.0, poll_s=0.001)
        seen.append(time.monotonic_ns() if record.kind is RecordKind.FRAME else None)
    committed = parent.recv()
    process.join()
    reader.close()
    shutil.rmtree(folder / "latency")
    lat = np.array([(s - c) / 1e6 for s, c in zip(seen, committed, strict=True) if s is not None])
    print(f"5b. ring buffer, commit-to-visible in another process ({lat.size} of {n} raw frames at 30 Hz, "
          f"reader polling every 1 ms, payload read and checksum verified)")
    print(f"   p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms  (goal p99 <= 50 ms)")


