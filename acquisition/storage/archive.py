"""``oms archive``: copy a session to another volume with verification, resumably.

The copy is a session folder of the same format whose data files grow (layout LINEAR)
instead of wrapping. Records are copied in commit order in batches; each batch is
synced at the destination, dropped from the page cache and re-read there, and only
then is the source camera's ``archive.mark`` advanced (freeing ring space in record
mode). Killed midway, a rerun recovers the destination and goes on from its newest
intact record. It may run while the session is still recording: it copies until a
pass finds nothing new.
"""

from __future__ import annotations

import errno
import os
import pathlib
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from acquisition.storage.checksum import payload_checksum
from acquisition.storage.format import (
    ENTRY_DTYPE,
    RECORD_HEADER_BYTES,
    RECORD_HEADER_DTYPE,
    RECORD_MAGIC,
    EntryKind,
    Layout,
    StorageFormatError,
    checked,
    seal,
)
from acquisition.storage.reader import CameraReader
from acquisition.storage.recovery import recover
from acquisition.storage.ring_files import RingFiles, VolumeFull, create_files, volume_full_message
from acquisition.storage.session_folder import (
    MANIFEST,
    ArchiveMark,
    camera_folder,
    read_archive_mark,
    read_manifest,
    write_archive_mark,
    write_json_atomically,
)

BATCH_RECORDS = 64


@dataclass
class CameraArchive:
    camera: str
    copied_frames: int = 0
    copied_gaps: int = 0
    already: int = 0  # records found at the destination from an earlier run
    lost_to_ring: int = 0  # overwritten in the source ring before they could be copied
    corrupt_at_source: int = 0


def _open_destination(dest: pathlib.Path, source: RingFiles) -> RingFiles:
    folder = camera_folder(dest, source.camera)
    if not (folder / "index.omsi").exists():
        create_files(folder, source.camera, source.session_id, capacity_bytes=0,
                     index_entries=source.index_entries, block=source.block, layout=Layout.LINEAR)
    files = RingFiles(folder, writable=True)
    if files.session_id != source.session_id or files.layout is not Layout.LINEAR:
        files.close()
        raise StorageFormatError(f"{folder}: holds another session or is no archive copy")
    return files


def _flush_and_verify(dest: RingFiles, fd: int, batch: list[np.void]) -> None:
    os.fdatasync(fd)
    os.fdatasync(dest.index_fd)
    os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)  # re-read from the device, not the cache
    for entry in batch:
        read = dest.read_record(int(entry["offset"]), int(entry["length"]))
        if read.payload is None or payload_checksum(read.payload) != int(entry["payload_xxh3"]):
            raise OSError(errno.EIO, f"{dest.data_path}: record seq {int(entry['seq'])} reads back wrong at the destination")


def _copy_record(reader: CameraReader, entry: np.void, fd: int, target: RingFiles, head: int,
                 result: CameraArchive) -> bool:
    """Copy one frame record byte for byte if it is intact at the source."""
    offset, length = int(entry["offset"]), int(entry["length"])
    raw = os.pread(reader.files.data_fd, length, reader.files.physical(offset))
    intact = len(raw) == length >= RECORD_HEADER_BYTES
    if intact:
        header = np.frombuffer(raw[:RECORD_HEADER_BYTES], RECORD_HEADER_DTYPE)
        end = reader.files.block + int(header["payload_bytes"][0])
        intact = (header["magic"][0] == RECORD_MAGIC and header["check"][0] == checked(header)[0]
                  and int(header["seq"][0]) == int(entry["seq"]) and end <= length
                  and payload_checksum(raw[reader.files.block : end]) == int(entry["payload_xxh3"]))
    if not intact:
        if reader.overwritten(offset):
            result.lost_to_ring += 1
        else:
            result.corrupt_at_source += 1
        return False
    try:
        written = os.pwrite(fd, raw, target.physical(head))
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise VolumeFull(errno.ENOSPC, volume_full_message(target.data_path, length)) from None
        raise
    if written != length:
        raise VolumeFull(errno.ENOSPC, volume_full_message(target.data_path, length))
    result.copied_frames += 1
    return True


def archive_camera(source_dir: pathlib.Path, dest: pathlib.Path, camera: str,
                   progress: Callable[[int], None] = lambda n: None) -> CameraArchive:
    result = CameraArchive(camera)
    reader = CameraReader(camera_folder(source_dir, camera))
    target = _open_destination(dest, reader.files)
    fd = os.open(target.data_path, os.O_WRONLY)
    try:
        state = recover(target)
        for slot in state.dropped_slots:
            target.entries[slot] = np.zeros((), ENTRY_DTYPE)
        head, done_seq = state.head, state.next_seq - 1
        result.already = state.frames + sum(state.gaps.values())
        mark = read_archive_mark(reader.files.folder)
        while True:
            todo = reader.committed_entries()
            todo = todo[todo["seq"] > done_seq]
            if todo.size == 0:
                break
            batch: list[np.void] = []
            last_source_end = mark.end
            for position, entry in enumerate(todo):
                kind = EntryKind(int(entry["kind"]))
                copy = entry.copy()
                keep = True
                if kind is EntryKind.FRAME:
                    keep = _copy_record(reader, entry, fd, target, head, result)
                    if keep:
                        copy["offset"] = head
                        head += int(entry["length"])
                    last_source_end = max(last_source_end, int(entry["offset"]) + int(entry["length"]))
                else:
                    result.copied_gaps += 1
                if keep:
                    slot = int(entry["trigger_index"]) % target.index_entries
                    row = seal(np.array([copy], ENTRY_DTYPE))
                    target.entries[slot : slot + 1] = row
                    if kind is EntryKind.FRAME:
                        batch.append(row[0])
                done_seq = int(entry["seq"])
                progress(1)
                if len(batch) >= BATCH_RECORDS or position == todo.size - 1:
                    _flush_and_verify(target, fd, batch)
                    target.live["next_seq"], target.live["head"] = done_seq + 1, head
                    target.live["synced_seq"] = done_seq + 1
                    mark = ArchiveMark(done_seq + 1, last_source_end, str(dest))
                    write_archive_mark(reader.files.folder, mark)
                    batch = []
        if done_seq + 1 > mark.seq:  # resumed after the copy was verified but before the mark
            entries = reader.committed_entries()
            done = entries[(entries["seq"] <= done_seq) & (entries["kind"] == EntryKind.FRAME)]
            end = int((done["offset"] + done["length"]).max()) if done.size else 0
            write_archive_mark(reader.files.folder, ArchiveMark(done_seq + 1, max(end, mark.end), str(dest)))
    finally:
        os.close(fd)
        target.close()
        reader.close()
    return result


def archive_session(source: pathlib.Path, dest_root: pathlib.Path,
                    progress: Callable[[int], None] = lambda n: None) -> tuple[pathlib.Path, list[CameraArchive]]:
    """Copy ``source`` into ``dest_root/<session folder name>``; resumes an earlier copy."""
    source = pathlib.Path(source)
    manifest = read_manifest(source)
    dest = pathlib.Path(dest_root) / source.name
    if dest.resolve() == source.resolve():
        raise ValueError(f"{dest}: the destination is the session folder itself")
    if (dest / MANIFEST).exists():
        existing = read_manifest(dest)
        if existing.session_id != manifest.session_id:
            raise StorageFormatError(f"{dest}: holds session {existing.session_id}, not {manifest.session_id}")
    else:
        dest.mkdir(parents=True, exist_ok=True)
        needed = 1 << 20
        if shutil.disk_usage(dest).free < needed:
            raise VolumeFull(errno.ENOSPC, volume_full_message(dest, needed))
        document = dict(manifest.document, archived_from=str(source.resolve()), archived_ns=time.time_ns())
        write_json_atomically(dest / MANIFEST, document)
    return dest, [archive_camera(source, dest, name, progress) for name in manifest.cameras]
