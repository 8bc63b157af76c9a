"""The payload checksum: XXH3-64 (seed 0), chosen by cost.

Measured by ``benchmarks/storage_bench.py`` on a 1.31 MB frame: XXH3-64 ~0.03 ms,
CRC32C (google-crc32c, hardware) ~0.06 ms, zlib.crc32 ~0.26 ms; at 330 frames/s XXH3
takes ~1 % of one core. docs/storage.md has the figures and the reasoning.
"""

from __future__ import annotations

import xxhash


def payload_checksum(payload: bytes | memoryview) -> int:
    return xxhash.xxh3_64_intdigest(payload)
