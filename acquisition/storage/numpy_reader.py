"""A reader of OMS session folders that needs nothing but NumPy and the standard library.

Copy this one file next to your data in ten years' time: it reads format version 1 as
written down in docs/storage.md, independently of the rest of the appliance.

    import numpy_reader as nr
    for camera in nr.cameras(session):
        table = nr.frame_table(session, camera)     # structured array, one row per record
        image = nr.read_frame(session, camera, int(table["trigger_index"][0]))

Raw payloads decode here. JPEG payloads need an image library (Pillow, OpenCV or
imageio); "lossless" payloads (zstd of row differences) need the ``zstandard`` package:
both are decoded if importable, else ``read_frame`` says what to install and
``read_payload`` still hands out the bytes. Payload checksums are XXH3-64; they are
verified where the ``xxhash`` package is importable (``verify=True``).
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

VERSION = 1
BLOCK = 4096
LIVE_OFFSET = 2048
NONE_I64 = np.iinfo(np.int64).min
KINDS = {1: "frame", 2: "missed_pulse", 3: "transport_loss"}
PIXEL_FORMATS = {1: "Mono8", 2: "BayerRG8", 3: "RGB8", 4: "Mono12p", 5: "BayerRG12p"}
ENCODINGS = {0: "raw", 1: "jpeg", 2: "lossless"}

DATA_HEADER = np.dtype([("magic", "S8"), ("version", "<u4"), ("header_bytes", "<u4"), ("layout", "<u4"),
                        ("block", "<u4"), ("capacity_bytes", "<u8"), ("session_id", "S16"), ("camera", "S32"),
                        ("created_ns", "<i8"), ("check", "<u8")])
INDEX_HEADER = np.dtype([("magic", "S8"), ("version", "<u4"), ("header_bytes", "<u4"), ("layout", "<u4"),
                         ("entry_bytes", "<u4"), ("capacity_entries", "<u8"), ("session_id", "S16"),
                         ("camera", "S32"), ("data_capacity_bytes", "<u8"), ("check", "<u8")])
LIVE = np.dtype([("next_seq", "<u8"), ("head", "<u8"), ("synced_seq", "<u8"), ("writer_pid", "<u8"),
                 ("newest_trigger", "<i8")])
RECORD_HEADER = np.dtype([("magic", "<u4"), ("version", "<u2"), ("header_bytes", "<u2"), ("seq", "<u8"),
                          ("trigger_index", "<i8"), ("device_frame_id", "<i8"), ("device_timestamp_ns", "<i8"),
                          ("host_receive_ns", "<i8"), ("width", "<u4"), ("height", "<u4"), ("stride", "<u4"),
                          ("pixel_format", "u1"), ("encoding", "u1"), ("status", "u1"), ("filter_rows", "u1"),
                          ("payload_bytes", "<u8"), ("payload_xxh3", "<u8"), ("session_id", "S16"),
                          ("camera", "S32"), ("reserved", "S24"), ("check", "<u8")])
ENTRY = np.dtype([("seq", "<u8"), ("trigger_index", "<i8"), ("kind", "<u8"), ("offset", "<u8"),
                  ("length", "<u8"), ("host_receive_ns", "<i8"), ("payload_xxh3", "<u8"), ("check", "<u8")])
RECORD_MAGIC = 0x46534D4F


def fold_check(rows: np.ndarray) -> np.ndarray:
    """The check of each row of a structured array whose last field is ``check``."""
    words = np.ascontiguousarray(rows).view(np.uint64).reshape(rows.shape[0], -1)[:, :-1]
    h = np.full(words.shape[0], 0x9E3779B97F4A7C15, dtype=np.uint64)
    for column in range(words.shape[1]):
        h ^= words[:, column]
        h *= np.uint64(0xFF51AFD7ED558CCD)
        h ^= h >> np.uint64(29)
    return h


def _header(path: pathlib.Path, dtype: np.dtype, magic: bytes) -> np.void:
    raw = np.fromfile(path, np.uint8, dtype.itemsize)
    if raw.size < dtype.itemsize:
        raise ValueError(f"{path}: truncated")
    header = raw.view(dtype)
    if header["magic"][0] != magic or header["check"][0] != fold_check(header)[0]:
        raise ValueError(f"{path}: not an OMS file or a corrupt header")
    if int(header["version"][0]) > VERSION:
        raise ValueError(f"{path}: format version {int(header['version'][0])} is newer than this reader ({VERSION})")
    return header[0]


def cameras(session: str | os.PathLike) -> list[str]:
    manifest = json.loads((pathlib.Path(session) / "manifest.json").read_text(encoding="utf-8"))
    return [c["name"] for c in manifest["cameras"]]


def _files(session, camera):
    folder = pathlib.Path(session) / "cameras" / camera
    data = _header(folder / "frames.omsr", DATA_HEADER, b"OMSRING")
    index = _header(folder / "index.omsi", INDEX_HEADER, b"OMSINDEX")
    return folder, data, index


def index_entries(session: str | os.PathLike, camera: str) -> np.ndarray:
    """Every index entry whose check holds, by trigger index (frames and gaps)."""
    folder, _, index = _files(session, camera)
    entries = np.fromfile(folder / "index.omsi", ENTRY, int(index["capacity_entries"]), offset=BLOCK)
    good = (entries["seq"] != 0) & (entries["check"] == fold_check(entries)) & np.isin(entries["kind"], [1, 2, 3])
    entries = entries[good]
    return entries[np.argsort(entries["trigger_index"], kind="stable")]


def _physical(data: np.void, offset: int) -> int:
    capacity = int(data["capacity_bytes"])
    return BLOCK + (offset % capacity if int(data["layout"]) == 0 else offset)


def read_record(session, camera: str, trigger_index: int, *, verify: bool = True) -> tuple[np.void, bytes]:
    """(record header, payload bytes) of a frame; ValueError for a gap, a missing or a bad record."""
    folder, data, _ = _files(session, camera)
    entries = index_entries(session, camera)
    hit = entries[entries["trigger_index"] == trigger_index]
    if hit.size == 0:
        raise ValueError(f"camera {camera}: no record of trigger index {trigger_index}")
    entry = hit[-1]
    if int(entry["kind"]) != 1:
        raise ValueError(f"camera {camera}: trigger index {trigger_index} is a {KINDS[int(entry['kind'])]} gap")
    with open(folder / "frames.omsr", "rb") as handle:
        handle.seek(_physical(data, int(entry["offset"])))
        raw = handle.read(int(entry["length"]))
    header = np.frombuffer(raw[: RECORD_HEADER.itemsize], RECORD_HEADER)
    if (header.size != 1 or header["magic"][0] != RECORD_MAGIC or header["check"][0] != fold_check(header)[0]
            or int(header["seq"][0]) != int(entry["seq"])):
        raise ValueError(f"camera {camera}: trigger index {trigger_index}: record overwritten or corrupt")
    start = int(data["block"])  # the payload starts one block into the record
    payload = raw[start : start + int(header["payload_bytes"][0])]
    if verify:
        try:
            import xxhash
        except ImportError:
            pass  # cannot verify without xxhash; the record header's own check still held
        else:
            if xxhash.xxh3_64_intdigest(payload) != int(header["payload_xxh3"][0]):
                raise ValueError(f"camera {camera}: trigger index {trigger_index}: payload checksum mismatch")
    return header[0], payload


def _shape(header: np.void) -> tuple[int, ...]:
    fmt = PIXEL_FORMATS[int(header["pixel_format"])]
    width, height = int(header["width"]), int(header["height"])
    if fmt in ("Mono12p", "BayerRG12p"):
        return (width * height * 3 // 2,)
    return (height, width, 3) if fmt == "RGB8" else (height, width)


def read_frame(session, camera: str, trigger_index: int, *, verify: bool = True) -> np.ndarray:
    """The frame's pixels as uint8: (H, W), (H, W, 3) or the packed bytes of 12-bit formats."""
    header, payload = read_record(session, camera, trigger_index, verify=verify)
    encoding = ENCODINGS[int(header["encoding"])]
    shape = _shape(header)
    if encoding == "raw":
        return np.frombuffer(payload, np.uint8).reshape(shape)
    if encoding == "lossless":
        try:
            import zstandard
        except ImportError:
            raise ImportError("this frame is zstd-compressed: install the 'zstandard' package to decode it") from None
        delta = np.frombuffer(zstandard.ZstdDecompressor().decompress(payload, max_output_size=int(np.prod(shape))),
                              np.uint8).reshape(shape)
        rows = int(header["filter_rows"])
        if rows == 0:
            return delta
        image = np.empty_like(delta)
        for phase in range(rows):  # undo "row minus the row `rows` above, mod 256"
            np.cumsum(delta[phase::rows], axis=0, dtype=np.uint8, out=image[phase::rows])
        return image
    try:
        import cv2
        flag = cv2.IMREAD_GRAYSCALE if len(shape) == 2 else cv2.IMREAD_COLOR
        return cv2.imdecode(np.frombuffer(payload, np.uint8), flag)
    except ImportError:
        pass
    try:
        import io

        from PIL import Image
        return np.asarray(Image.open(io.BytesIO(payload)))
    except ImportError:
        raise ImportError("this frame is JPEG: install Pillow or OpenCV to decode it") from None


def frame_table(session, camera: str) -> np.ndarray:
    """One row per record: trigger_index, kind (1 frame, 2 missed pulse, 3 transport loss),
    seq, host_receive_ns (frames: from the record header; gaps: from the entry)."""
    entries = index_entries(session, camera)
    table = np.zeros(entries.size, [("trigger_index", "<i8"), ("kind", "u1"), ("seq", "<u8"),
                                    ("host_receive_ns", "<i8")])
    for name in table.dtype.names:
        table[name] = entries[name]
    return table
