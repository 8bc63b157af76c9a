"""Figures 3 and 4: sustained raw ring write against a bare O_DIRECT loop, and JPEG
through the storage path against a bare ``cv2.imencode`` loop."""

from __future__ import annotations

import mmap
import os
import pathlib
import shutil
import time
from concurrent.futures import ThreadPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import FrameMeta, RingConfig, SessionWriter
from acquisition.storage.format import BLOCK
from acquisition.storage.writer import page_aligned_empty
from storage_bench_parts.common import FRAME_BYTES, RATE, SEED, H, W


# --- 3. sustained raw write vs bare O_DIRECT loop -----------------------------------------
def bare_odirect_loop(path: pathlib.Path, size: int, chunk: int, total: int) -> float:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    os.posix_fallocate(fd, 0, size)
    os.close(fd)
    fd = os.open(path, os.O_WRONLY | os.O_DIRECT)
    buffer = mmap.mmap(-1, chunk)
    buffer[:] = np.random.default_rng(SEED).integers(0, 255, chunk, np.uint8).tobytes()
    slots = size // chunk
    started = time.perf_counter()
    for i in range(total // chunk):
        os.pwrite(fd, buffer, (i % slots) * chunk)
    os.fdatasync(fd)
    elapsed = time.perf_counter() - started
    os.close(fd)
    path.unlink()
    return (total // chunk) * chunk / elapsed


def ring_writer_rate(folder: pathlib.Path, ring_bytes: int, total: int, frame: np.ndarray,
                     cameras: int = 1) -> tuple[float, bool]:
    """Bytes/s of ``cameras`` rings (``ring_bytes`` in all) written at once, one thread each,
    as the daemon's encode pool writes its cameras; ``total`` bytes in all."""
    record = BLOCK + FRAME_BYTES  # header block + payload
    config = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW,
                        ring_bytes=ring_bytes // cameras // record * record, index_entries=1 << 16,
                        sync_interval_s=0.5)
    names = [f"cam{c:02d}" for c in range(cameras)]
    n = total // record // cameras
    with SessionWriter.create(folder / "write", names, config) as session:

        def write(name: str) -> None:
            writer = session.camera(name)
            for k in range(n):
                writer.write_frame(FrameMeta(name, k, k, k, time.time_ns(), W, H, "Mono8", W), frame)
            writer.sync()

        started = time.perf_counter()
        with ThreadPoolExecutor(cameras) as pool:
            list(pool.map(write, names))
        elapsed = time.perf_counter() - started
        direct = session.camera(names[0]).status().direct_io
    shutil.rmtree(folder / "write")
    return n * cameras * record / elapsed, direct


def bench_sustained_write(folder: pathlib.Path, ring_bytes: int, total: int, frame: np.ndarray, rounds: int,
                          cameras: int) -> None:
    """Alternates bare loop and ring writer (this machine's disk and cores are shared): medians."""
    record = BLOCK + FRAME_BYTES
    aligned = page_aligned_empty(frame.shape)  # as the daemon copies frames out of the camera buffer
    aligned[:] = frame
    spare = np.empty(frame.size + 2 * BLOCK, np.uint8)
    start = (-spare.ctypes.data) % BLOCK + 64  # 64 bytes past a page boundary
    unaligned = spare[start : start + frame.size].reshape(frame.shape)
    unaligned[:] = frame
    runs: dict[str, list[float]] = {"bare": [], "pool": [], "one": [], "copy": []}
    for _ in range(rounds):
        runs["bare"].append(bare_odirect_loop(folder / "bare.bin", ring_bytes, record, total))
        rate, direct = ring_writer_rate(folder, ring_bytes, total, aligned, cameras)
        runs["pool"].append(rate)
        runs["one"].append(ring_writer_rate(folder, ring_bytes, total, aligned, 1)[0])
        runs["copy"].append(ring_writer_rate(folder, ring_bytes, total, unaligned, 1)[0])
    median = {k: float(np.median(v)) for k, v in runs.items()}
    b = median["bare"]
    print(f"\n3. sustained raw write, ring mode, {ring_bytes / 2**30:.2f} GiB of ring, {total / 2**30:.2f} GiB written "
          f"a run, {rounds} alternating runs, medians (O_DIRECT {'on' if direct else 'off'})")
    labels = {
        "bare": "bare O_DIRECT loop (one file, one thread)",
        "pool": f"ring writers, {cameras} cameras x 1 thread, page-aligned frames",
        "one": "ring writer, 1 camera, page-aligned frame (no copy)",
        "copy": "ring writer, 1 camera, unaligned frame (staging copy)",
    }
    for key, label in labels.items():
        rate = median[key]
        print(f"   {label:55s} {rate / 1e6:7.1f} MB/s {rate / record:6.0f} frames/s  ratio {rate / b:.3f}  runs "
              + ", ".join(f"{x / 1e6:.0f}" for x in runs[key]))
    print(f"   goal: ratio >= 0.85; design rate {RATE} frames/s = {RATE * record / 1e6:.0f} MB/s")


# --- 4. JPEG through the storage path vs bare imencode --------------------------------------
def bench_jpeg_path(folder: pathlib.Path, frames: list[np.ndarray], n: int, threads: int, rounds: int) -> None:
    cv2.setNumThreads(1)
    cameras = [f"cam{c:02d}" for c in range(11)]  # one local server: 11 cameras, one writer each
    config = RingConfig(mode=StorageMode.RING, encoding=Encoding.JPEG, jpeg_quality=90, ring_bytes=64 << 20,
                        index_entries=1 << 14)

    def bare(i: int) -> int:
        return len(cv2.imencode(".jpg", frames[i % len(frames)], [cv2.IMWRITE_JPEG_QUALITY, 90])[1])

    bare_runs, ours_runs, bare_cpu, ours_cpu = [], [], [], []
    for r in range(rounds):  # alternating: this machine's cores are shared
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(bare, range(threads * 2)))
            started, cpu = time.perf_counter(), time.process_time()
            list(pool.map(bare, range(n)))
            bare_runs.append(n / (time.perf_counter() - started))
            bare_cpu.append((time.process_time() - cpu) / n * 1e3)
        with SessionWriter.create(folder / f"jpeg{r}", cameras, config) as session:

            def stored(i: int, session=session) -> None:
                camera = cameras[i % len(cameras)]
                session.write_frame(FrameMeta(camera, i // len(cameras), i, i, time.time_ns(), W, H, "Mono8", W),
                                    frames[i % len(frames)])

            with ThreadPoolExecutor(threads) as pool:
                started, cpu = time.perf_counter(), time.process_time()
                list(pool.map(stored, range(n)))
                ours_runs.append(n / (time.perf_counter() - started))
                ours_cpu.append((time.process_time() - cpu) / n * 1e3)
        shutil.rmtree(folder / f"jpeg{r}")
    b, o = float(np.median(bare_runs)), float(np.median(ours_runs))
    print(f"\n4. JPEG q90 of rendered studio frames, {threads} threads, {n} frames a run, {rounds} alternating runs")
    print(f"   bare cv2.imencode  : median {b:7.1f} frames/s; runs " + ", ".join(f"{x:.0f}" for x in bare_runs))
    print(f"   storage path       : median {o:7.1f} frames/s (encode + checksum + commit, 11 cameras' rings); runs "
          + ", ".join(f"{x:.0f}" for x in ours_runs))
    print(f"   ratio              : {o / b:.3f}  (goal >= 0.9); pairwise " + ", ".join(
        f"{x / y:.2f}" for x, y in zip(ours_runs, bare_runs, strict=True)))
    bc, oc = float(np.median(bare_cpu)), float(np.median(ours_cpu))
    print(f"   CPU per frame      : bare {bc:.2f} ms, storage path {oc:.2f} ms: CPU-bound throughput ratio "
          f"{bc / oc:.3f} (robust to the machine's other load)")


