"""Payload encodings: raw, JPEG at the rig's quality, and the lossless one.

The lossless encoding ("lossless" in the rig file, ``ZSTD_ROWDELTA`` on disk) replaces
each row by its difference from the row ``filter_rows`` above (mod 256; 2 for Bayer
mosaics so that like colours are subtracted, 1 otherwise), then compresses with zstd
level 1. On the simulated studio's frames it is 2.1x smaller than raw at ~1.5 ms a
1280x1024 frame on one core (PNG level 1: ~25 ms, JPEG-XL effort 1: ~4 ms, plain
zstd: 1.5x): see ``benchmarks/storage_bench.py`` and ``docs/storage.md``. Undoing it
needs the ``zstandard`` package (or the ``zstd`` tool) and one ``np.cumsum``.
"""

from __future__ import annotations

import cv2
import numpy as np

from acquisition.storage.format import EncodingCode

BAYER_FORMATS = frozenset({"BayerRG8"})
PACKED_FORMATS = frozenset({"Mono12p", "BayerRG12p"})
ZSTD_LEVEL = 1


def _zstd():
    import zstandard  # imported late: only the lossless encoding needs it

    return zstandard


def filter_rows_for(pixel_format: str) -> int:
    return 2 if pixel_format in BAYER_FORMATS else 1


def row_delta(image: np.ndarray, rows: int) -> np.ndarray:
    """(H, ...) uint8 -> (H, ...) uint8: row i minus row i-rows (mod 256), first rows kept."""
    out = np.empty_like(image)
    out[:rows] = image[:rows]
    np.subtract(image[rows:], image[:-rows], out=out[rows:])
    return out


def undo_row_delta(delta: np.ndarray, rows: int) -> np.ndarray:
    """Inverse of :func:`row_delta`: a running sum mod 256 down each row phase."""
    out = np.empty_like(delta)
    for phase in range(rows):
        np.cumsum(delta[phase::rows], axis=0, dtype=np.uint8, out=out[phase::rows])
    return out


class Encoder:
    """Turns one image into payload bytes; one per thread (zstd contexts are not shared)."""

    def __init__(self, encoding: EncodingCode, *, jpeg_quality: int = 90) -> None:
        if not isinstance(jpeg_quality, int) or not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be an integer within 1..100, got {jpeg_quality!r}")
        self.encoding = EncodingCode(encoding)
        self.jpeg_quality = jpeg_quality
        self._zstd = (
            _zstd().ZstdCompressor(level=ZSTD_LEVEL)
            if self.encoding is EncodingCode.ZSTD_ROWDELTA
            else None
        )

    def encode(self, image: np.ndarray, pixel_format: str) -> tuple[memoryview | bytes, int]:
        """(payload, filter_rows). Raw payloads are a view of ``image`` (no copy)."""
        if self.encoding is EncodingCode.RAW:
            return memoryview(np.ascontiguousarray(image)).cast("B"), 0
        if self.encoding is EncodingCode.JPEG:
            if pixel_format in PACKED_FORMATS:
                raise ValueError(f"JPEG cannot store the packed 12-bit pixel format {pixel_format}")
            ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise ValueError(f"JPEG encoding failed for a {image.shape} {image.dtype} image")
            return memoryview(buffer).cast("B"), 0
        rows = 0 if pixel_format in PACKED_FORMATS or image.ndim == 1 else filter_rows_for(pixel_format)
        data = row_delta(image, rows) if rows else np.ascontiguousarray(image)
        return self._zstd.compress(memoryview(data).cast("B")), rows


def decode(
    payload: bytes | memoryview,
    encoding: int,
    shape: tuple[int, ...],
    filter_rows: int,
) -> np.ndarray:
    """Payload -> uint8 image of ``shape`` ((H, W), (H, W, 3) or (N,) for packed formats)."""
    code = EncodingCode(encoding)
    if code is EncodingCode.RAW:
        return np.frombuffer(payload, dtype=np.uint8).reshape(shape)
    if code is EncodingCode.JPEG:
        flag = cv2.IMREAD_GRAYSCALE if len(shape) == 2 else cv2.IMREAD_COLOR
        image = cv2.imdecode(np.frombuffer(payload, dtype=np.uint8), flag)
        if image is None or image.shape != shape:
            raise ValueError(f"JPEG payload does not decode to a {shape} image")
        return image
    size = int(np.prod(shape))
    raw = _zstd().ZstdDecompressor().decompress(bytes(payload), max_output_size=size)
    data = np.frombuffer(raw, dtype=np.uint8).reshape(shape)
    return undo_row_delta(data, filter_rows) if filter_rows else data
