"""Figure 7: recovery time after a crash for a 4-hour index."""

from __future__ import annotations

import os
import pathlib
import shutil
import time
import uuid

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import CameraWriter, RingConfig
from acquisition.storage.checksum import payload_checksum
from acquisition.storage.format import (
    BLOCK,
    ENTRY_DTYPE,
    FORMAT_VERSION,
    PIXEL_FORMAT_CODES,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    EntryKind,
    seal,
)
from acquisition.storage.ring_files import RingFiles, create_files
from acquisition.storage.session_folder import camera_folder, new_manifest, write_json_atomically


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

