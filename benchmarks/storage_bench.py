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
import os
import pathlib
import shutil
import tempfile

os.environ.setdefault("OMP_NUM_THREADS", "1")

from storage_bench_parts.common import studio_frames
from storage_bench_parts.encoding import bench_checksums, bench_encodings
from storage_bench_parts.latency import bench_live_tap, bench_ring_latency
from storage_bench_parts.recovery import bench_recovery
from storage_bench_parts.write_path import bench_jpeg_path, bench_sustained_write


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
