"""Crash safety: ``kill -9`` of a writer process at random points, and power loss.

The writer runs in a forked child (imports already loaded: a fork costs milliseconds,
so 200 kills fit in a few seconds). It reports each acknowledged commit through a
pipe; after the kill, every acknowledged record must read back intact and nothing the
reader returns may be torn. Power loss: the child syncs at a known point, writes on,
is killed, then the files are cut (zeroed, as unwritten preallocated blocks read) and
garbled past that sync point.
"""

from __future__ import annotations

import os
import pathlib
import random
import signal
import struct
import time

import numpy as np
import pytest

from acquisition.storage import CameraReader, CameraWriter, RecordKind, SessionWriter
from acquisition.storage.recovery import recover
from acquisition.storage.ring_files import RingFiles
from acquisition.storage.session_folder import camera_folder
from tests.storage_helpers import meta, pattern, small_config

pytestmark = pytest.mark.system
KILLS = 200
CONFIG = small_config(ring_bytes=256 * 3 * 400, index_entries=4096, sync_interval_s=0.005)


def _child(session: pathlib.Path, write_fd: int, sync_after: int | None, config=CONFIG,
           limit: int | None = None) -> None:
    """Reopen the camera (recovery), then write frames until killed (or, with ``limit``,
    that many, then wait to be killed); never returns."""
    try:
        writer = CameraWriter.open(session, "cam", config)
        k = 0 if writer.recovery.newest_trigger is None else writer.recovery.newest_trigger + 1
        written = 0
        while True:
            commit = writer.write_frame(meta("cam", k), pattern(k))
            os.write(write_fd, struct.pack("<qq", k, commit.seq))
            written += 1
            if sync_after is not None and written == sync_after:
                synced = writer.sync()
                os.write(write_fd, struct.pack("<qq", -1, synced))
                os.write(write_fd, struct.pack("<qq", -2, writer.files.physical(writer._head)))
            k += 1
            while limit is not None and written >= limit:
                time.sleep(1.0)
    except BaseException:
        os._exit(3)


def _run_and_kill(session: pathlib.Path, delay_s: float, sync_after: int | None = None,
                  config=CONFIG, after_records: int = 0, limit: int | None = None) -> list[tuple[int, int]]:
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        _child(session, write_fd, sync_after, config, limit)
    os.close(write_fd)
    raw = b""
    if sync_after is not None:  # handshake: kill only after the child reported its sync point
        while struct.pack("<q", -2) not in [raw[i : i + 8] for i in range(0, len(raw), 16)]:
            chunk = os.read(read_fd, 16)
            assert chunk, "the writer child died before its sync point"
            raw += chunk
    while len(raw) < 16 * after_records:  # kill only once the child acknowledged this many
        chunk = os.read(read_fd, 1 << 16)
        assert chunk, "the writer child died before it wrote enough"
        raw += chunk
    time.sleep(delay_s)
    os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status), f"writer child exited by itself with status {status}"
    while chunk := os.read(read_fd, 1 << 16):
        raw += chunk
    os.close(read_fd)
    return [struct.unpack_from("<qq", raw, i) for i in range(0, len(raw) - len(raw) % 16, 16)]


def _check_everything_reads_intact(session: pathlib.Path, acknowledged: dict[int, int], *,
                                   everything: bool = True) -> None:
    with CameraReader(camera_folder(session, "cam")) as reader:
        for k in acknowledged:
            record = reader.read(k)
            assert record.kind in (RecordKind.FRAME, RecordKind.OVERWRITTEN), (k, record.kind, record.detail)
            if record.kind is RecordKind.FRAME:
                assert np.array_equal(record.image(), pattern(k))
        for record in reader.records() if everything else ():  # nothing torn is ever served
            if record.kind not in (RecordKind.FRAME, RecordKind.OVERWRITTEN):
                slot = record.trigger_index % reader.index_entries
                entry = reader.files.entries[slot]
                raise AssertionError(f"{record} entry {entry} live {reader.files.live} header {reader.files.read_record(int(entry['offset']), 768, payload=False).header}")
            if record.kind is RecordKind.FRAME:
                assert np.array_equal(record.image(), pattern(record.trigger_index))


def test_kill_minus_nine_at_random_points_loses_no_acknowledged_record(tmp_path):
    session = tmp_path / "s"
    SessionWriter.create(session, ["cam"], CONFIG).close()
    rng = random.Random(20261215)
    acknowledged: dict[int, int] = {}
    torn_or_tail = 0
    for kill in range(KILLS):
        for k, seq in _run_and_kill(session, rng.uniform(0.0, 0.06)):
            acknowledged[k] = seq
        files = RingFiles(camera_folder(session, "cam"))
        try:
            report = recover(files)
        finally:
            files.close()
        torn_or_tail += report.torn_entries + report.uncommitted_tail
        # The newest acknowledged records (the ring holds 400 of 3 blocks), and every
        # 20th kill all that the index holds.
        newest = max(acknowledged, default=0)
        _check_everything_reads_intact(session, {k: s for k, s in acknowledged.items() if k > newest - 50},
                                       everything=kill % 20 == 0)
    assert len(acknowledged) > KILLS  # the children did write between kills
    _check_everything_reads_intact(session, {})
    with CameraWriter.open(session, "cam", CONFIG) as writer:
        assert writer.recovery.torn_records == 0
    print(f"{KILLS} kills, {len(acknowledged)} acknowledged records, {torn_or_tail} torn or uncommitted tails dropped")


def test_a_sync_point_lagging_more_than_a_ring_reports_overwritten_not_torn(tmp_path):
    """On a loaded disk the background sync can fall more than one ring behind the writer;
    the old records past the sync point that the ring has since reused are overwritten,
    not torn (CI saw 1-200 such "torn" records after a kill)."""
    session = tmp_path / "s"
    config = small_config(ring_bytes=256 * 3 * 400, index_entries=4096, sync_interval_s=3600.0)
    SessionWriter.create(session, ["cam"], config).close()
    reports = _run_and_kill(session, 0.0, config=config, after_records=1200)  # 3 rings unsynced
    files = RingFiles(camera_folder(session, "cam"))
    try:
        assert int(files.live["synced_seq"][0]) <= 1
        report = recover(files)
    finally:
        files.close()
    assert report.torn_records == 0, report
    assert report.overwritten > 400 and 395 <= report.frames <= 400, report
    newest = max(k for k, _ in reports)
    _check_everything_reads_intact(session, {k: s for k, s in reports if k > newest - 50})


def _garble(path: pathlib.Path, start: int, end: int, rng: random.Random) -> None:
    if end <= start:
        return
    with open(path, "r+b") as handle:
        cut = rng.randrange(start, end)
        handle.seek(cut)
        handle.write(bytes(end - cut))  # never reached the device: reads as zeros
        for _ in range(3):
            at = rng.randrange(start, end)
            handle.seek(at)
            handle.write(rng.randbytes(min(64, end - at)))


@pytest.mark.parametrize("trial", range(12))
def test_power_loss_loses_at_most_what_followed_the_last_sync(tmp_path, trial):
    session = tmp_path / "s"
    config = small_config(ring_bytes=256 * 3 * 400, index_entries=4096, sync_interval_s=3600.0)
    SessionWriter.create(session, ["cam"], config).close()
    rng = random.Random(trial)
    # At most 2,000 records, fewer than the index's 4,096 entries: a parent held off the CPU
    # for longer than its delay would otherwise let the child wrap the index, reuse the
    # durable records' slots after the sync, and this test tear those unsynced slots: a
    # durable index then reads as not written, though its frame was overwritten anyway
    # (the frame ring holds ~400 records). A power loss that soon after the sync is the case.
    reports = _run_and_kill(session, 0.002 + 0.01 * rng.random(), sync_after=20 + trial, config=config,
                            limit=2000)
    marks = {k: v for k, v in reports if k < 0}
    assert -1 in marks, "the child was killed before its sync point"
    synced_seq, synced_end = marks[-1], marks[-2]
    acknowledged = {k: seq for k, seq in reports if k >= 0}
    folder = camera_folder(session, "cam")
    files = RingFiles(folder)
    unsynced_slots = np.flatnonzero(np.array(files.entries)["seq"] >= synced_seq)
    newest_end = files.physical(int(files.live["head"][0]))
    files.close()
    if newest_end > synced_end:
        _garble(folder / "frames.omsr", synced_end, newest_end, rng)
    for slot in unsynced_slots[rng.sample(range(unsynced_slots.size), min(5, unsynced_slots.size))]:
        _garble(folder / "index.omsi", 4096 + 64 * int(slot), 4096 + 64 * int(slot) + 64, rng)
    with CameraWriter.open(session, "cam", config) as writer:
        report = writer.recovery
    durable = {k: s for k, s in acknowledged.items() if s < synced_seq}
    assert len(durable) == synced_seq - 1
    _check_everything_reads_intact(session, durable)
    assert report.frames >= len(durable)
    unsynced = len(acknowledged) - len(durable)
    if unsynced:  # what followed the sync point was cut and garbled: recovery noticed
        assert report.torn_entries + report.torn_records > 0 or report.frames < len(acknowledged)
