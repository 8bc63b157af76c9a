"""Frame storage figures of the storage issue, each with its baseline measured in the same run.

1. Checksums per 1.31 MB frame (XXH3-64, CRC32C, zlib.crc32) and their share of one core at 330 frames/s.
2. Encodings of the simulated studio's rendered frames: cost per frame (one core), size, and
   the cores 330 frames/s needs (raw, JPEG q90, the lossless encoding, and the candidates).
3. Sustained raw write, ring mode, fixed-size ring on the benchmark volume, as a fraction of
   a bare sequential O_DIRECT write loop over a file of the same size.
4. JPEG q90 through the storage path (encode + checksum + commit) from N threads, as a
   fraction of a bare ``cv2.imencode`` loop on the same frames and thread count.
5. Commit-to-visible latency for a reader in another process: live tap and ring buffer.
6. Live-tap publish cost per 1.31 MB frame against one bare memcpy.
7. Recovery time after a crash for a 4-hour index: 432,000 records a camera, 11 cameras.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/storage_bench.py [--dir /work/...] [--quick]

Benchmark files (at most ~2.5 GB at once) go under ``--dir`` (default: a temporary folder
beside the repository, on /work's disk) and are deleted at the end.
"""

from __future__ import annotations

import argparse
import mmap
import multiprocessing
import os
import pathlib
import shutil
import tempfile
import time
import uuid
import zlib
from concurrent.futures import ThreadPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
import xxhash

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
from acquisition.storage.checksum import payload_checksum
from acquisition.storage.codecs import Encoder
from acquisition.storage.format import (
    BLOCK,
    ENTRY_DTYPE,
    FORMAT_VERSION,
    PIXEL_FORMAT_CODES,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    EncodingCode,
    EntryKind,
    seal,
)
from acquisition.storage.ring_files import RingFiles, create_files
from acquisition.storage.session_folder import camera_folder, new_manifest, write_json_atomically
from acquisition.storage.writer import page_aligned_empty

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


# --- 1. checksums ------------------------------------------------------------------------
def bench_checksums(frame: np.ndarray) -> None:
    data = frame.tobytes()
    candidates = {"XXH3-64 (xxhash)": lambda: xxhash.xxh3_64_intdigest(data),
                  "zlib.crc32": lambda: zlib.crc32(data)}
    try:
        import google_crc32c

        candidates["CRC32C (google-crc32c)"] = lambda: google_crc32c.value(data)
    except ImportError:
        pass
    try:
        import crc32c

        candidates["CRC32C (crc32c)"] = lambda: crc32c.crc32c(data)
    except ImportError:
        pass
    candidates["memcpy (reference)"] = lambda: bytearray(data)
    print("\n1. checksum of one 1.31 MB frame (CPU time, one thread)")
    for name, fn in candidates.items():
        ms = per_call_ms(fn, 200)
        print(f"   {name:24s} {ms:7.3f} ms   {ms * RATE / 10:5.2f} % of one core at {RATE} frames/s")


# --- 2. encodings --------------------------------------------------------------------------
def bench_encodings(frames: list[np.ndarray]) -> None:
    import zstandard

    candidates = {
        "raw": Encoder(EncodingCode.RAW),
        "JPEG q90 (cv2, libjpeg-turbo)": Encoder(EncodingCode.JPEG, jpeg_quality=90),
        "lossless: row delta + zstd 1": Encoder(EncodingCode.ZSTD_ROWDELTA),
    }
    table = {name: (lambda f, e=e: e.encode(f, "Mono8")[0]) for name, e in candidates.items()}
    plain = zstandard.ZstdCompressor(level=1)
    table["zstd 1 of the raw bytes"] = lambda f: plain.compress(f.tobytes())
    table["PNG level 1 (cv2)"] = lambda f: cv2.imencode(".png", f, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1]
    try:
        import lz4.frame

        table["lz4 of the raw bytes"] = lambda f: lz4.frame.compress(f.tobytes())
    except ImportError:
        print("   (lz4 not installed: skipped)")
    try:
        import imagecodecs

        table["JPEG-XL effort 1 lossless (1 thread)"] = lambda f: imagecodecs.jpegxl_encode(
            f, effort=1, distance=0, lossless=True, numthreads=1)
        table["lossless JPEG (libjpeg-turbo)"] = lambda f: imagecodecs.jpeg8_encode(f, lossless=True)
    except ImportError:
        print("   (imagecodecs not installed: JPEG-XL and lossless JPEG skipped)")
    print(f"\n2. encodings of {len(frames)} rendered studio frames (1280x1024 Mono8, CPU time, one thread)")
    print(f"   {'encoding':38s} {'ms/frame':>9s} {'MB/frame':>9s} {'ratio':>6s} {'cores at 330/s':>15s}")
    for name, fn in table.items():
        sizes = [len(fn(f)) for f in frames]
        started = time.process_time()
        for f in frames:
            fn(f)
        ms = (time.process_time() - started) / len(frames) * 1e3
        mb = np.mean(sizes) / 1e6
        print(f"   {name:38s} {ms:9.2f} {mb:9.3f} {FRAME_BYTES / 1e6 / mb:6.2f} {ms * RATE / 1e3:15.2f}")
    decoder = zstandard.ZstdDecompressor()
    encoded = candidates["lossless: row delta + zstd 1"].encode(frames[0], "Mono8")[0]
    from acquisition.storage.codecs import decode

    ms = per_call_ms(lambda: decode(encoded, EncodingCode.ZSTD_ROWDELTA, (H, W), 1), 20)
    print(f"   lossless decode: {ms:.2f} ms a frame ({decoder.__class__.__module__})")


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


# --- 7. recovery of a 4-hour index ---------------------------------------------------------
def build_camera(session: pathlib.Path, camera: str, session_id: uuid.UUID, n: int, unsynced: int) -> None:
    """Write a camera's files as the writer would after n commits, vectorised (a 4-hour
    session written frame by frame would take hours here), then crash it: the last
    ``unsynced`` records lie past the sync point and an uncommitted record follows."""
    block = 256
    record = 2 * block  # header block + one block of payload
    folder = camera_folder(session, camera)
    capacity = (n + 1024) * record
    create_files(folder, camera, session_id, capacity_bytes=capacity, index_entries=1 << 19, block=block)
    payload = np.arange(16, dtype=np.uint8).tobytes()
    digest = payload_checksum(payload)
    k = np.arange(n, dtype=np.int64)
    headers = np.zeros(n, RECORD_HEADER_DTYPE)
    headers["magic"], headers["version"], headers["header_bytes"] = RECORD_MAGIC, FORMAT_VERSION, RECORD_HEADER_BYTES
    headers["seq"], headers["trigger_index"], headers["device_frame_id"] = k + 1, k, k + 1
    headers["device_timestamp_ns"], headers["host_receive_ns"] = k * 33_333_333, k * 33_333_333
    headers["width"], headers["height"], headers["stride"] = 4, 4, 4
    headers["pixel_format"], headers["payload_bytes"], headers["payload_xxh3"] = PIXEL_FORMAT_CODES["Mono8"], 16, digest
    headers["session_id"], headers["camera"] = session_id.bytes, camera.encode()
    seal(headers)
    records = np.zeros((n, record), np.uint8)
    records[:, :RECORD_HEADER_BYTES] = headers.view(np.uint8).reshape(n, RECORD_HEADER_BYTES)
    records[:, block : block + 16] = np.frombuffer(payload, np.uint8)
    entries = np.zeros(1 << 19, ENTRY_DTYPE)
    entries["seq"][:n], entries["trigger_index"][:n], entries["kind"][:n] = k + 1, k, int(EntryKind.FRAME)
    entries["offset"][:n], entries["length"][:n], entries["payload_xxh3"][:n] = k * record, record, digest
    entries["host_receive_ns"][:n] = k * 33_333_333
    seal(entries[:n])
    tail = records[n - 1].copy()  # an uncommitted record written after the last commit
    tail_header = tail[:RECORD_HEADER_BYTES].view(RECORD_HEADER_DTYPE)
    tail_header["seq"], tail_header["trigger_index"] = n + 1, n
    seal(tail_header)
    with open(folder / "frames.omsr", "r+b") as handle:
        handle.seek(BLOCK)
        handle.write(records.tobytes())
        handle.write(tail.tobytes())
    with open(folder / "index.omsi", "r+b") as handle:
        handle.seek(BLOCK)
        handle.write(entries.tobytes())
    files = RingFiles(folder, writable=True)
    files.live["next_seq"], files.live["head"], files.live["synced_seq"] = n + 1, n * record, n + 1 - unsynced
    files.close()


def bench_recovery(folder: pathlib.Path, n: int, cameras: int) -> None:
    session = folder / "recovery"
    session.mkdir()
    session_id = uuid.uuid4()
    names = [f"cam{i:02d}" for i in range(cameras)]
    started = time.perf_counter()
    for name in names:
        build_camera(session, name, session_id, n, unsynced=15)  # 0.5 s of frames at 30 Hz
    write_json_atomically(session / "manifest.json", new_manifest(session_id, [{"name": c} for c in names]))
    built = time.perf_counter() - started
    for name in names:  # cold page cache: recovery reads the device
        for file in camera_folder(session, name).iterdir():
            fd = os.open(file, os.O_RDONLY)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            os.close(fd)
    config = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW, ring_bytes=1, block=256, direct_io=False)
    started = time.perf_counter()
    reports = []
    for name in names:
        writer = CameraWriter.open(session, name, config)
        reports.append(writer.recovery)
        writer.close()
    elapsed = time.perf_counter() - started
    size = sum(f.stat().st_size for f in session.rglob("*") if f.is_file())
    shutil.rmtree(session)
    frames = sum(r.frames for r in reports)
    tails = sum(r.uncommitted_tail for r in reports)
    print(f"\n7. recovery after a crash: {cameras} cameras x {n} records ({size / 1e9:.2f} GB of files, built in "
          f"{built:.1f} s; page cache dropped first)")
    print(f"   {elapsed:.2f} s for all cameras ({elapsed / cameras * 1e3:.0f} ms a camera); {frames} intact frames, "
          f"{tails} uncommitted tails dropped  (goal <= 10 s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=pathlib.Path, default=None, help="benchmark volume folder (default: beside the repo)")
    parser.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run, not the figures)")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    base = args.dir or pathlib.Path(__file__).resolve().parents[2]
    folder = pathlib.Path(tempfile.mkdtemp(prefix="oms-storage-bench-", dir=base))
    ring_bytes, total = (256 << 20, 512 << 20) if args.quick else (1 << 30, 3 << 29)
    free = shutil.disk_usage(folder).free
    need = max(ring_bytes, 256 << 20) + (1 << 30 if not args.quick else 0) + (1 << 30)
    if free < need * 2:
        raise SystemExit(f"{folder}: {free / 1e9:.1f} GB free, the benchmark needs about {need * 2 / 1e9:.1f} GB")
    print(f"benchmark folder {folder} ({free / 1e9:.0f} GB free), {os.cpu_count()} cores, threads {args.threads}")
    try:
        frames = studio_frames(4 if args.quick else 8)
        bench_checksums(frames[0])
        bench_encodings(frames)
        bench_sustained_write(folder, ring_bytes, total, frames[0], 1 if args.quick else 3, args.threads)
        bench_jpeg_path(folder, frames, 100 if args.quick else 400, args.threads, 1 if args.quick else 5)
        bench_live_tap(200 if args.quick else 1000)
        bench_ring_latency(folder, 60 if args.quick else 300)
        bench_recovery(folder, 20_000 if args.quick else 432_000, 2 if args.quick else 11)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
