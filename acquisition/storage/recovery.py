"""Recovery: what a camera's files hold after a crash, and which records to trust.

Runs when a writer reopens a camera (after ``kill -9`` or a power loss) and under
``oms session verify``. Every index entry is checked vectorised (its fold check); the
frame records that were not yet synced when the writer stopped (seq >= the stored
``synced_seq``, which only ever lags) are re-read and their checksums verified, so a
record whose data never reached the disk is dropped, never served.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from acquisition.storage.checksum import payload_checksum
from acquisition.storage.format import RECORD_HEADER_BYTES, EntryKind, Layout, checked, round_up
from acquisition.storage.ring_files import RingFiles


@dataclass(frozen=True)
class RecoveryReport:
    camera: str
    frames: int  # intact frame records (overwritten ones not counted)
    gaps: dict[str, int]  # gap records by kind
    torn_entries: int  # index entries whose check failed (a write cut short)
    torn_records: int  # committed-looking entries whose record failed its checksum
    uncommitted_tail: bool  # a record was written but its commit never happened
    overwritten: int  # ring mode: entries whose data the ring has since overwritten
    next_seq: int
    head: int  # logical end of the newest intact record
    newest_trigger: int | None
    duration_s: float
    dropped_slots: tuple[int, ...] = field(default=(), repr=False)  # index slots to clear

    @property
    def clean(self) -> bool:
        return not (self.torn_entries or self.torn_records or self.uncommitted_tail)

    def summary(self) -> str:
        gaps = ", ".join(f"{n} {kind}" for kind, n in self.gaps.items()) or "no gaps"
        return (
            f"camera {self.camera}: {self.frames} frames, {gaps}, {self.torn_entries} torn entries, "
            f"{self.torn_records} torn records dropped"
            + (", an uncommitted tail record dropped" if self.uncommitted_tail else "")
            + (f", {self.overwritten} overwritten by the ring" if self.overwritten else "")
        )

    def as_dict(self) -> dict:
        return {
            "camera": self.camera, "frames": self.frames, "gaps": self.gaps,
            "torn_entries": self.torn_entries, "torn_records": self.torn_records,
            "uncommitted_tail": self.uncommitted_tail, "overwritten": self.overwritten,
            "next_seq": self.next_seq, "head": self.head, "newest_trigger": self.newest_trigger,
            "duration_s": round(self.duration_s, 4),
        }


NEWEST_VERIFIED = 32
OLDEST_VERIFIED = 4
GAP_NAMES = {EntryKind.MISSED_PULSE: "missed_pulse", EntryKind.TRANSPORT_LOSS: "transport_loss"}


def valid_entries(entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(valid, torn) boolean masks over an index: occupied and checked, occupied and not."""
    words = entries.view(np.uint64).reshape(entries.shape[0], -1)
    occupied = words.any(axis=1)
    valid = occupied & (entries["check"] == checked(entries))
    valid &= np.isin(entries["kind"], [int(k) for k in (EntryKind.FRAME, *GAP_NAMES)])
    return valid, occupied & ~valid


def record_intact(files: RingFiles, entry: np.void) -> bool:
    read = files.read_record(int(entry["offset"]), int(entry["length"]))
    if read.header is None or read.payload is None:
        return False
    header = read.header
    return (
        int(header["seq"]) == int(entry["seq"])
        and int(header["trigger_index"]) == int(entry["trigger_index"])
        and int(header["payload_xxh3"]) == int(entry["payload_xxh3"])
        and payload_checksum(read.payload) == int(entry["payload_xxh3"])
    )


def recover(files: RingFiles, *, verify_all: bool = False) -> RecoveryReport:
    """Scan one camera. ``verify_all`` re-reads every frame's checksum (verify), else only
    the records past the last sync point (reopen after a crash)."""
    started = time.perf_counter()
    entries = np.array(files.entries)  # one copy: the writer may be running (verify)
    valid, torn = valid_entries(entries)
    synced = int(files.live["synced_seq"][0])
    frame = valid & (entries["kind"] == EntryKind.FRAME)
    # Past the last sync point, plus the newest few whatever synced_seq says (a garbled
    # header page must not hide a torn tail).
    latest = np.sort(entries["seq"][frame])[-NEWEST_VERIFIED:]
    floor = min(synced, int(latest[0])) if latest.size else synced
    suspect = np.flatnonzero(frame & ((entries["seq"] >= floor) | verify_all))
    bad = [int(i) for i in suspect if not record_intact(files, entries[i])]
    frame[bad] = False
    valid[bad] = False
    head = int((entries["offset"][frame] + entries["length"][frame]).max()) if frame.any() else 0
    next_seq = int(entries["seq"][valid].max()) + 1 if valid.any() else 1
    # A record written after the newest commit but never committed (killed in between):
    # in ring mode its write may have overwritten the oldest records.
    tail = files.read_record(head, RECORD_HEADER_BYTES, payload=False).header
    uncommitted = tail is not None and int(tail["seq"]) >= next_seq
    overwritten = 0
    bad_oldest: list[int] = []  # overwritten by the torn tail: their slots are cleared
    if files.layout is Layout.RING and frame.any():
        frontier = head + (files.block + round_up(int(tail["payload_bytes"]), files.block) if uncommitted else files.block)
        published = int(files.live["head"][0])  # the writer publishes it before each write
        if head <= published <= head + files.capacity_bytes:  # a garbled live page is ignored
            frontier = max(frontier, published)
        # A record that failed its checksum where the ring has since written was
        # overwritten, not torn: the sync point can lag the writer by more than one ring
        # on a loaded disk, so such old records are among those verified.
        reused = [i for i in bad if int(entries["offset"][i]) + files.capacity_bytes < frontier]
        bad = sorted(set(bad) - set(reused))
        bad_oldest.extend(reused)
        stale = frame & (entries["offset"] + files.capacity_bytes < frontier)
        # Those the torn tail reached (past the committed head) are cleared from the
        # index, so that a reader never judges them by a frontier that moved back.
        bad_oldest.extend(int(i) for i in np.flatnonzero(stale & (entries["offset"] + files.capacity_bytes >= head)))
        # The oldest survivors lie where a torn tail write may have reached: verify them.
        survivors = np.flatnonzero(frame & ~stale)
        oldest = survivors[np.argsort(entries["offset"][survivors])[:OLDEST_VERIFIED]]
        for i in oldest:
            if not record_intact(files, entries[i]):
                stale[i] = True
                bad_oldest.append(int(i))
        overwritten = int(stale.sum()) + len(reused)
        frame &= ~stale
        valid &= ~stale
    newest = int(entries["trigger_index"][valid].max()) if valid.any() else None
    gaps = {name: int((valid & (entries["kind"] == kind)).sum()) for kind, name in GAP_NAMES.items()}
    return RecoveryReport(
        camera=files.camera,
        frames=int(frame.sum()),
        gaps={k: v for k, v in gaps.items() if v},
        torn_entries=int(torn.sum()),
        torn_records=len(bad),
        uncommitted_tail=bool(uncommitted),
        overwritten=overwritten,
        next_seq=next_seq,
        head=head,
        newest_trigger=newest,
        duration_s=time.perf_counter() - started,
        dropped_slots=tuple(int(i) for i in np.flatnonzero(torn)) + tuple(bad) + tuple(bad_oldest),
    )
