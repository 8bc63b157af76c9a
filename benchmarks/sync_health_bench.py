"""Sync health and trigger-index assignment: cost per trigger index, and a 4-hour soak.

1. Sync-health cost per trigger index at 62 cameras (goal < 0.1 ms), two ways the
   global server can feed it: one second of telemetry at a time (6 hosts x 11 cameras x
   30 frames a call, then ``advance``), and one trigger index at a time (62 frames a
   call, ``advance`` after each). Reference in the same run: the same per-index checks
   (who delivered, spread, missing) written as a plain Python loop over dicts.
2. Trigger-index assignment cost per frame (``TriggerIndexAssigner.assign``).
3. The accelerated soak: ``--pulses`` (432,000 = 4 h at 30 Hz) through one assigner per
   camera (``--cameras``, 100 ppm drift of alternating sign, 16-bit frame-id wraps,
   missed pulses, transport losses, late, very late, duplicated and reordered frames, a
   reconnect) into sync health, one second of telemetry at a time, in accelerated time.
   Reports misfiled frames (ground truth known), unexplained gaps, and memory over the
   soak (RSS, and tracemalloc of the assigners and sync health with ``--tracemalloc``).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/sync_health_bench.py [--pulses 432000] [--cameras 11]
        [--tracemalloc] [--cost-seconds 60]

``--pulses 0`` measures the costs only.

Fixed seeds throughout.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
import tracemalloc

import numpy as np
import psutil

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

from sync_streams import PERIOD_NS, make_stream

from acquisition.local_server import Decision, PulseTimeline, TriggerIndexAssigner
from acquisition.rig_model import SyncSettings
from global_server.sync_health import SyncHealth

T0 = 10_000_000_000


def per_index_cost(n_cameras: int, seconds: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    names = [f"cam_{i + 1}" for i in range(n_cameras)]
    hosts = np.array_split(np.arange(n_cameras), 6)
    per_s = 30
    n = seconds * per_s
    k_all = np.arange(n)
    edge = T0 + np.round(k_all * PERIOD_NS)
    jitter = rng.normal(0, 20_000, (n, n_cameras))
    drop = rng.random((n, n_cameras)) < 0.001
    out: dict[str, float] = {}

    # batched: one second of telemetry per host per call
    h = SyncHealth(names, PulseTimeline(T0, PERIOD_NS), SyncSettings())
    batches = []
    for s in range(seconds):
        ks = k_all[s * per_s : (s + 1) * per_s]
        calls = []
        for cams in hosts:
            kk, cc = np.meshgrid(ks, cams, indexing="ij")
            keep = ~drop[kk, cc]
            kk, cc = kk[keep], cc[keep]
            calls.append((cc, kk, edge[kk] + jitter[kk, cc], (edge[kk] + 6e6).astype(np.int64)))
        batches.append((calls, int(edge[ks[-1]]) + 1))
    t = time.perf_counter()
    for calls, now in batches:
        for cc, kk, ex, rv in calls:
            h.record_frames(cc, kk, ex, rv)
        h.advance(now)
    out["batched_us"] = (time.perf_counter() - t) / n * 1e6

    # one index at a time
    h = SyncHealth(names, PulseTimeline(T0, PERIOD_NS), SyncSettings())
    cams = np.arange(n_cameras)
    rows = [
        (cams[~drop[k]], np.full(int((~drop[k]).sum()), k), edge[k] + jitter[k][~drop[k]],
         np.full(int((~drop[k]).sum()), int(edge[k] + 6e6)))
        for k in range(n)
    ]  # fmt: skip
    t = time.perf_counter()
    for k, (cc, kk, ex, rv) in enumerate(rows):
        h.record_frames(cc, kk, ex, rv)
        h.advance(int(edge[k]) + 1)
    out["per_index_us"] = (time.perf_counter() - t) / n * 1e6

    # reference: the same checks per index as a plain Python loop over dicts
    frames: dict[int, dict[str, float]] = {}
    t = time.perf_counter()
    final = -1
    threshold = 1e6
    alarms = 0
    wait = 15
    for k in range(n):
        row = frames.setdefault(k, {})
        for c in range(n_cameras):
            if not drop[k, c]:
                row[names[c]] = float(edge[k] + jitter[k, c]) - float(edge[k])
        while final < k - wait:
            final += 1
            got = frames.pop(final)
            missing = [name for name in names if name not in got]
            values = list(got.values())
            spread = max(values) - min(values) if len(values) > 1 else 0.0
            alarms += len(missing) + (spread > threshold)
    out["python_loop_us"] = (time.perf_counter() - t) / n * 1e6
    return out


def assigner_cost(frames: int) -> float:
    stream = make_stream(frames, seed=5)
    a = TriggerIndexAssigner("cam_1", PulseTimeline(T0, PERIOD_NS), receive_latency_ns=6_000_000)
    ids, ts, recv = stream.frame_id.tolist(), stream.device_ts.tolist(), stream.recv_ns.tolist()
    t = time.perf_counter()
    for i in range(len(ids)):
        a.assign(ids[i], ts[i], recv[i])
    return (time.perf_counter() - t) / len(ids) * 1e6


def soak(pulses: int, n_cameras: int, trace: bool) -> None:
    names = [f"cam_{i + 1}" for i in range(n_cameras)]
    t = time.perf_counter()
    streams = [
        make_stream(
            pulses, seed=100 + c, drift_ppm=100.0 if c % 2 == 0 else -100.0,
            first_frame_id=int(65_535 - 1_000 * (c + 1)),
            reconnects=((pulses // 3, 150),) if c == 2 else (),
        )
        for c in range(n_cameras)
    ]  # fmt: skip
    print(f"  streams generated in {time.perf_counter() - t:.1f} s; "
          f"frame-id wraps per camera: {min(s.wraps for s in streams)}..{max(s.wraps for s in streams)}")  # fmt: skip
    timeline = PulseTimeline(T0, PERIOD_NS)
    assigners = [TriggerIndexAssigner(n, timeline, receive_latency_ns=6_000_000) for n in names]
    health = SyncHealth(names, timeline, SyncSettings())
    lists = [
        (s.frame_id.tolist(), s.device_ts.tolist(), s.recv_ns.tolist(), s.true_index.tolist())
        for s in streams
    ]
    pos = [0] * n_cameras
    seconds = int(np.ceil(pulses * PERIOD_NS / 1e9)) + 2
    misfiled = 0
    gaps = 0
    proc = psutil.Process()
    if trace:
        tracemalloc.start()
    rss, traced = [], []
    t = time.perf_counter()
    for sec in range(seconds):
        now = T0 + (sec + 1) * 1_000_000_000
        if timeline.emitted_by(now) >= pulses:
            health.end_pulses(pulses)  # the session controller stopped the generator
        cols, ks, ex, rv, uids = [], [], [], [], []
        for c, (ids, ts, recv, truth) in enumerate(lists):
            a, stream, i = assigners[c], streams[c], pos[c]
            while i < len(ids) and recv[i] < now:
                if i in stream.reanchor_at:
                    for g in a.reanchor():
                        health.record_gap(g)
                        gaps += 1
                x = a.assign(ids[i], ts[i], recv[i])
                if (
                    x.index is not None
                    and x.decision is not Decision.UNASSIGNABLE
                    and x.index != truth[i]
                ):
                    misfiled += 1
                if x.decision is Decision.FILED or x.decision is Decision.LATE:
                    cols.append(c)
                    ks.append(x.index)
                    ex.append(np.nan if x.exposure_ns is None else x.exposure_ns)
                    rv.append(recv[i])
                    uids.append(x.unwrapped_id)
                for g in x.gaps:
                    health.record_gap(g)
                    gaps += 1
                i += 1
            pos[c] = i
        if cols:
            health.record_frames(np.array(cols), ks, ex, rv, uids)
        if sec % 60 == 0:
            for c, a in enumerate(assigners):
                drift = a.snapshot().drift_ppm
                if drift is not None:
                    health.note_drift(names[c], drift)
        health.advance(now)
        if sec % 1800 == 0 or sec == seconds - 1:
            rss.append(proc.memory_info().rss / 2**20)
            if trace:
                traced.append(tracemalloc.get_traced_memory()[0] / 2**20)
    for a in assigners:
        for g in a.finish(pulses):
            health.record_gap(g)
            gaps += 1
    health.close(pulses)
    wall = time.perf_counter() - t
    snap = health.snapshot()
    frames = sum(len(s.frame_id) for s in streams)
    print(f"  {pulses} pulses x {n_cameras} cameras ({frames} deliveries) in {wall:.1f} s "
          f"({wall / frames * 1e6:.1f} µs a delivery, assign + sync health)")  # fmt: skip
    print(f"  misfiled frames: {misfiled}; gap records: {gaps}; "
          f"missing (camera, index): {sum(c.missing for c in snap.cameras)}; "
          f"unexplained: {sum(c.unexplained for c in snap.cameras)}")  # fmt: skip
    truth_missing = sum(len(s.missed) + len(s.lost) + len(s.disconnected) for s in streams)
    very_late = sum(int(s.very_late.sum()) for s in streams)
    print(
        f"  ground truth: {truth_missing} indices without a delivered frame, {very_late} very late"
    )
    print("  alarms:", {k: v for k, v in snap.alarms.items() if v})
    print(
        "  drift_ppm:",
        [round(c.drift_ppm, 2) for c in snap.cameras if c.drift_ppm is not None][:6],
        "...",
    )
    print("  RSS MiB every 30 min of session time:", " ".join(f"{m:.1f}" for m in rss))
    if trace:
        print("  tracemalloc MiB every 30 min:", " ".join(f"{m:.2f}" for m in traced))
        tracemalloc.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pulses", type=int, default=432_000)
    parser.add_argument("--cameras", type=int, default=11)
    parser.add_argument("--cost-seconds", type=int, default=60)
    parser.add_argument("--tracemalloc", action="store_true")
    args = parser.parse_args()
    print("1. sync-health cost per trigger index, 62 cameras")
    for key, value in per_index_cost(62, args.cost_seconds, seed=1).items():
        print(f"  {key}: {value:.1f} µs")
    print(
        f"2. TriggerIndexAssigner.assign: {assigner_cost(100_000):.2f} µs a frame (100,000 frames)"
    )
    if args.pulses > 0:  # --pulses 0: the cost figures only
        print("3. soak")
        soak(args.pulses, args.cameras, args.tracemalloc)


if __name__ == "__main__":
    main()
