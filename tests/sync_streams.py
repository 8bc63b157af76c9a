"""Synthetic frame streams of one triggered camera, with their ground truth.

Accelerated time: every time is computed, nothing sleeps. A stream has the faults the
trigger-index assigner must survive: clock drift, 16-bit frame-id wraps, missed pulses,
transport losses, late, very late (past the reorder window), duplicated and reordered
deliveries (an incomplete frame completed after newer ones), and reconnects (counter
and device clock restart; the assigner must be told to re-anchor).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

GIGE_MAX = 0xFFFF
PERIOD_NS = 1e9 / 30.0


@dataclass
class Stream:
    frame_id: np.ndarray  # delivery order
    device_ts: np.ndarray | None  # None: the device gives no timestamps
    recv_ns: np.ndarray
    true_index: np.ndarray
    duplicate: np.ndarray  # bool: this delivery repeats an earlier one
    very_late: np.ndarray  # bool: delivered past the reorder window
    reanchor_at: frozenset[int]  # delivery positions before which the camera was reopened
    missed: np.ndarray  # pulse indices the camera did not expose
    lost: np.ndarray  # pulse indices exposed but never delivered
    disconnected: np.ndarray  # pulse indices while the camera was gone
    wraps: int  # 16-bit frame-id wraps in the stream


def make_stream(
    n_pulses: int,
    *,
    seed: int,
    drift_ppm: float = 100.0,
    first_edge_ns: int = 10_000_000_000,
    period_ns: float = PERIOD_NS,
    first_frame_id: int = 65_000,
    timestamps: bool = True,
    p_missed: float = 0.002,
    p_lost: float = 0.002,
    p_late: float = 0.002,
    p_very_late: float = 0.0005,
    p_duplicate: float = 0.001,
    p_reorder: float = 0.002,
    reconnects: tuple[tuple[int, int], ...] = (),  # (first pulse gone, pulses gone)
    latency_ns: int = 5_000_000,
    late_anchor_ns: int = 0,  # the first frame after each reconnect this late (order kept)
) -> Stream:
    rng = np.random.default_rng(seed)
    k = np.arange(n_pulses, dtype=np.int64)
    edge = first_edge_ns + np.round(k * period_ns).astype(np.int64)
    gone = np.zeros(n_pulses, bool)
    segment = np.zeros(n_pulses, np.int64)
    for i, (start, length) in enumerate(reconnects):
        gone[start : start + length] = True
        segment[start + length :] = i + 1
    missed = (rng.random(n_pulses) < p_missed) & ~gone
    exposed = ~missed & ~gone
    # Frame counter per segment: the first segment starts at first_frame_id, later ones at 1.
    frame_id = np.zeros(n_pulses, np.int64)
    offsets = rng.integers(10**9, 10**12, size=len(reconnects) + 1)
    device_ts = np.zeros(n_pulses, np.int64)
    quiet = np.zeros(
        n_pulses, bool
    )  # pulses whose delivery must be on time (anchors, segment ends)
    for s in range(len(reconnects) + 1):
        sel = (segment == s) & exposed
        count = np.cumsum(sel)[sel] - 1
        first = first_frame_id if s == 0 else 1
        frame_id[sel] = (first - 1 + count) % GIGE_MAX + 1
        t = edge[sel] + 20_000  # trigger-to-exposure latency
        device_ts[sel] = offsets[s] + t + np.round(t * drift_ppm * 1e-6).astype(np.int64)
        where = np.flatnonzero(sel)
        if where.size:
            quiet[where[:4]] = True
            quiet[where[-40:]] = True
    device_ts += np.round(rng.normal(0.0, 2_000.0, n_pulses)).astype(np.int64)  # µs-scale jitter
    lost = exposed & (rng.random(n_pulses) < p_lost) & ~quiet
    delivered = exposed & ~lost
    recv = edge + latency_ns + rng.integers(0, 2_000_000, n_pulses)
    late = (rng.random(n_pulses) < p_late) & ~quiet
    recv[late] += rng.integers(40_000_000, 120_000_000, int(late.sum()))
    very_late = (rng.random(n_pulses) < p_very_late) & ~quiet & ~late
    recv[very_late] += 600_000_000  # 18 periods: past an 8-pulse reorder window
    reorder = (rng.random(n_pulses) < p_reorder) & ~quiet & ~late & ~very_late
    recv[reorder] += (rng.integers(1, 4, int(reorder.sum())) * period_ns).astype(
        np.int64
    ) + 1_000_000
    dup = delivered & (rng.random(n_pulses) < p_duplicate) & ~quiet
    idx = np.concatenate([np.flatnonzero(delivered), np.flatnonzero(dup)])
    is_dup = np.concatenate([np.zeros(int(delivered.sum()), bool), np.ones(int(dup.sum()), bool)])
    recv_all = recv[idx] + np.where(is_dup, 100_000, 0)
    order = np.lexsort((is_dup, recv_all))
    idx, is_dup, recv_all = idx[order], is_dup[order], recv_all[order]
    firsts = []
    for s in range(1, len(reconnects) + 1):
        in_segment = np.flatnonzero(segment[idx] == s)
        if in_segment.size:
            firsts.append(int(in_segment[0]))
    for p in firsts:  # a late first frame holds up the ones behind it (order kept)
        recv_all[p] += late_anchor_ns
        q = p + 1
        while late_anchor_ns and q < len(recv_all) and recv_all[q] <= recv_all[q - 1]:
            recv_all[q] = recv_all[q - 1] + 100_000
            q += 1
    ids_exposed = frame_id[exposed]
    wraps = int(np.sum(np.diff(ids_exposed) < -GIGE_MAX // 2))
    return Stream(
        frame_id=frame_id[idx],
        device_ts=device_ts[idx] if timestamps else None,
        recv_ns=recv_all,
        true_index=k[idx],
        duplicate=is_dup,
        very_late=very_late[idx] & ~is_dup,
        reanchor_at=frozenset(firsts),
        missed=np.flatnonzero(missed),
        lost=np.flatnonzero(lost),
        disconnected=np.flatnonzero(gone),
        wraps=wraps,
    )


def run_stream(assigner, stream: Stream):
    """Feed every delivery as a daemon would (moving refiled frames); returns
    (assignments, gaps) without ``finish``."""
    ids = stream.frame_id.tolist()
    ts = [None] * len(ids) if stream.device_ts is None else stream.device_ts.tolist()
    recv = stream.recv_ns.tolist()
    reanchor_at = stream.reanchor_at
    out = []
    gaps = []
    filed_at: dict[int, int] = {}  # index -> position, the last 64 filed
    for i in range(len(ids)):
        if i in reanchor_at:
            gaps.extend(assigner.reanchor())
        a = assigner.assign(ids[i], ts[i], recv[i])
        if a.refiled:
            moved = [(filed_at.pop(old), new) for old, new in a.refiled]
            for pos, new in moved:
                out[pos] = dataclasses.replace(out[pos], index=new)
                filed_at[new] = pos
        out.append(a)
        if a.decision.value == "filed":
            filed_at[a.index] = i
            if len(filed_at) > 64:
                del filed_at[next(iter(filed_at))]
        gaps.extend(a.gaps)
    return out, gaps
