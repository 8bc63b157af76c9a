"""Figures 1 and 2: checksums per frame and the encodings' cost and size."""

from __future__ import annotations

import os
import time
import zlib

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
import xxhash

from acquisition.storage.codecs import Encoder
from acquisition.storage.format import EncodingCode
from storage_bench_parts.common import FRAME_BYTES, RATE, H, W, per_call_ms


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


