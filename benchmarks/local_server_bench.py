"""Local-server benchmark: sim cameras (pattern mode, 1280×1024 Mono8, 30 Hz real-time
bus) through the HostRecorder to the ring buffer on this machine's disk.

    .venv/bin/python benchmarks/local_server_bench.py [--seconds 60] [--cameras 1 2 4 8]
        [--encodings raw jpeg] [--volume /var/tmp/oms-bench] [--jpeg-ratios] [--before DIR]

For each encoding, the camera counts are tried in order until one loses a frame:
  - zero loss: every pulse filed and committed at every camera, nothing dropped, no
    camera-side buffer overrun (the sim camera's ``lost_no_buffer``);
  - CPU per camera: this process's CPU time (user + system) / run time / cameras;
  - grab-to-committed latency p50/p99 (host receive to the writer's commit);
  - live-tap latency p50/p99 (host receive to the frame's publication in the tap, read
    back by a ``LiveTapReader``).
JPEG frames/s per core through the daemon as a fraction of a bare encode loop (goal
>= 0.9). Every ratio is CPU seconds (user + system, ``os.times``) a frame of a bare
``cv2.imencode`` loop / CPU seconds a frame through the daemon, at q90, on the same
frames: sim camera 1's first 16 pattern exposures (``JPEG_FRAMES``), in turn, each
1280×1024 Mono8 in a page-aligned buffer. Two bare loops, measured in the same process:
  - ``bare_same_frames``: imencode of those 16 buffers in turn (the reference: like the
    daemon, each encode reads a frame that is not the one just encoded);
  - ``bare_hot``: imencode of one frame (exposure 0) over and over, as the benchmark
    measured before: that frame stays in the core's cache and is the cheapest of the
    pattern, so it sets a bar no pipeline of fresh frames reaches (~12 % under the other).
Two daemon figures:
  - ``pool``: the encode-and-write path alone: each frame copied into a ``BufferPool``
    buffer (the grab thread's copy out of the driver's buffer), ``WritePool`` -> the JPEG
    encode, XXH3 checksum, O_DIRECT ring write and index entry, fed as fast as it takes
    frames; the whole process's CPU (feeder included) over the frames committed;
  - ``whole``: the recording process at 30 Hz (sim cameras, grab threads, assigner, live
    tap, write pool, ring sync, and the benchmark's own tap reader) over the frames
    committed; ``daemon_threads`` counts the grab, write and sync threads only (the sim
    camera's fetch is still inside the grab thread: a lower bound either way).
Three controls that say where the gap is:
  - ``bare_all_threads``: the bare loop on as many threads as the pool (``POOL_THREADS``),
    all at once: what sharing the cores and caches costs an encoder;
  - ``plain_thread_pool``: a feeder, a ``SimpleQueue`` and that many threads that only
    encode (no copy, no storage): what Python hand-offs and wake-ups cost;
  - ``pool_without_copy``: the pool path fed the frames themselves instead of a copy:
    the most that encoding straight from the driver's buffer could save.
``--before DIR`` (a checkout of the earlier code, e.g. ``git worktree add``) measures
these figures for that code and this tree alternately, each run in a fresh process with
this file as the harness, and prints both with their medians:

    .venv/bin/python benchmarks/local_server_bench.py --before /tmp/before --cameras 4 --seconds 15

The ring is in ring mode (256 MiB a camera, overwriting) so a long run needs no archive.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid

import cv2
import numpy as np

from acquisition.cameras.sim import SimBackend
from acquisition.livetap import LiveTapReader
from acquisition.local_server.host_recorder import HostRecorder
from acquisition.rig_model import Encoding, StorageMode
from acquisition.rigfile import load_rig_file
from acquisition.storage import RingConfig
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

SEED = 0
RATE_HZ = 30.0
JPEG_FRAMES = 16  # distinct camera frames both sides of the JPEG ratio encode, in turn
POOL_THREADS = 2  # the pool figure's encoders, and the all-threads bare loop's: this VM's cores


def write_rig(folder: pathlib.Path, n: int, encoding: str) -> pathlib.Path:
    cams = "\n".join(f'[[camera]]\nname = "cam_{i + 1}"\nserial = "SIM-{i + 1:04d}"\nhost = "bench"\n'
                     for i in range(n))
    quality = "jpeg_quality = 90\n" if encoding == "jpeg" else ""
    path = folder / "rig.toml"
    path.write_text(f"""
[defaults.camera]
backend = "sim"
exposure_us = 2000.0
n_buffers = 32

[[host]]
name = "bench"
address = "127.0.0.1"

{cams}
[trigger]
device = "sim"
host = "bench"
rate_hz = {RATE_HZ}

[storage]
volume = "{folder}"
mode = "ring"
encoding = "{encoding}"
{quality}
[endpoints]
control = "tcp://127.0.0.1:5550"
telemetry = "tcp://127.0.0.1:5551"
pose_stream = "tcp://127.0.0.1:5552"
""")
    return path


def run_once(volume: pathlib.Path, n: int, encoding: str, seconds: float) -> dict:
    folder = pathlib.Path(tempfile.mkdtemp(prefix=f"oms-bench-{encoding}-{n}-", dir=volume))
    try:
        rig = load_rig_file(write_rig(folder, n, encoding))
        bus = SimulatedTriggerBus()
        backend = SimBackend(n, bus=bus, clock_seed=SEED)
        ring = RingConfig(mode=StorageMode.RING, encoding=Encoding(encoding), jpeg_quality=90,
                          ring_bytes=256 << 20, index_entries=1 << 14)
        prefix = f"bench{os.getpid()}"
        recorder = HostRecorder(rig, "bench", backend, folder / "session", pulses=bus, ring=ring,
                                live_tap_prefix=prefix, buffers_per_camera=32)
        tap_latency: list[int] = []
        try:
            reader = LiveTapReader(prefix, rig.camera_names)
            recorder.arm()
            bus.configure(TriggerConfig(rate_hz=RATE_HZ))
            bus.arm()
            pulses = int(seconds * RATE_HZ)
            threads0 = thread_cpu_by_name()
            cpu0, t0 = os.times(), time.perf_counter()
            bus.start(pulses)
            seen = dict.fromkeys(rig.camera_names, -1)
            while bus.status().state.value == "running":
                for name in rig.camera_names:  # sample the tap like a live-pose worker would
                    frame = reader.newest(name)
                    if frame is not None and frame.trigger_index != seen[name]:
                        seen[name] = frame.trigger_index
                        tap_latency.append(frame.published_ns - frame.host_receive_ns)
                time.sleep(0.005)
            time.sleep(0.5)  # the last frames reach the host
            threads1 = thread_cpu_by_name()  # before stop: its drain and final sync are not per frame
            recorder.stop(pulses_emitted=pulses)
            cpu1, t1 = os.times(), time.perf_counter()
            reader.close()
            status = recorder.status()
            counters = [g.camera.device_counters() for g in recorder.grabbers.values() if g.camera is not None]
        finally:
            recorder.close()
            backend.close()
            bus.close()
        cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
        committed = sum(s.committed for s in status)
        latencies = np.concatenate([np.fromiter(recorder.pool.stats[s.camera].latency_ns, np.int64) for s in status])
        lost = sum(s.dropped for s in status) + sum(c.lost_no_buffer for c in counters) + sum(
            pulses - s.committed for s in status)
        groups: dict[str, float] = {}
        for (name, ident), seconds_used in threads1.items():
            group = name.split("-")[0] if name.startswith(("grab-", "write-", "ring-sync-")) else name
            group = "ring-sync" if group == "ring" else group
            groups[group] = groups.get(group, 0.0) + seconds_used - threads0.get((name, ident), 0.0)
        per_frame = {g: round(1e3 * v / max(committed, 1), 3) for g, v in sorted(groups.items(), key=lambda x: -x[1])}
        return {
            "cameras": n, "encoding": encoding, "seconds": round(t1 - t0, 1), "pulses": pulses,
            "committed": committed, "lost": int(lost), "zero_loss": lost == 0,
            "cpu_per_camera_percent": round(100 * cpu_s / (t1 - t0) / n, 1),
            "frames_per_cpu_s": round(committed / cpu_s, 1) if cpu_s else None,
            "cpu_ms_per_frame": round(1e3 * cpu_s / max(committed, 1), 3),
            # the daemon's own threads: grab (the sim camera's fetch is in it), write pool, ring sync
            "daemon_threads_ms_per_frame": round(sum(per_frame.get(g, 0.0) for g in ("grab", "write", "ring-sync")), 3),
            "threads_ms_per_frame": per_frame,
            "commit_latency_ms": {"p50": p(latencies, 50), "p99": p(latencies, 99)},
            "tap_latency_ms": {"p50": p(np.array(tap_latency), 50), "p99": p(np.array(tap_latency), 99),
                               "samples": len(tap_latency)},
        }
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def p(values, q: float) -> float | None:
    """Percentile ``q`` of nanosecond values, in ms."""
    return float(np.percentile(values, q) / 1e6) if len(values) else None


def camera_frames(count: int = JPEG_FRAMES) -> list[np.ndarray]:
    """The frames the JPEG figures encode: sim camera 1's first ``count`` pattern exposures,
    each in a page-aligned buffer like the write pool's."""
    from acquisition.cameras.frame_source import PatternSource
    from acquisition.storage.writer import page_aligned_empty

    source = PatternSource(1280, 1024)
    frames = []
    for k in range(count):
        frame = page_aligned_empty((1024, 1280))
        frame[...] = source.frame(0, k)
        frames.append(frame)
    return frames


def cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def bare_jpeg_cpu_ms(frames: list[np.ndarray], count: int) -> float:
    """A bare ``cv2.imencode`` loop (q90) over ``frames`` in turn: CPU ms a frame."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 90]
    cv2.imencode(".jpg", frames[0], params)
    c0 = cpu_s()
    for i in range(count):
        cv2.imencode(".jpg", frames[i % len(frames)], params)
    return 1e3 * (cpu_s() - c0) / count


def bare_jpeg_all_threads(frames: list[np.ndarray], count: int, threads: int) -> float:
    """The bare loop on ``threads`` threads at once (as many as the write pool runs), each
    over ``frames`` in turn from its own offset: CPU ms a frame. The pool's encoders share
    the cores, caches and memory bus; this loop shows what that sharing alone costs."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 90]
    per_thread = count // threads
    start = threading.Barrier(threads + 1)

    def loop(offset: int) -> None:
        start.wait()
        for i in range(per_thread):
            cv2.imencode(".jpg", frames[(offset + i) % len(frames)], params)

    workers = [threading.Thread(target=loop, args=(k * len(frames) // threads,)) for k in range(threads)]
    for worker in workers:
        worker.start()
    c0 = cpu_s()
    start.wait()
    for worker in workers:
        worker.join()
    return 1e3 * (cpu_s() - c0) / (per_thread * threads)


def plain_pool_jpeg_cpu_ms(frames: list[np.ndarray], count: int, threads: int, in_flight: int = 16) -> float:
    """A control: a bare thread pool (a feeder, a ``SimpleQueue``, ``threads`` workers that
    only encode, a semaphore of ``in_flight`` frames), with no copy and no storage: CPU ms a
    frame. What hand-offs and wake-ups between Python threads cost on this machine."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 90]
    jobs: queue.SimpleQueue[int | None] = queue.SimpleQueue()
    free = threading.Semaphore(in_flight)

    def work() -> None:
        while (i := jobs.get()) is not None:
            cv2.imencode(".jpg", frames[i % len(frames)], params)
            free.release()

    workers = [threading.Thread(target=work) for _ in range(threads)]
    for worker in workers:
        worker.start()
    c0 = cpu_s()
    for i in range(count):
        free.acquire()
        jobs.put(i)
    for _ in workers:
        jobs.put(None)
    for worker in workers:
        worker.join()
    return 1e3 * (cpu_s() - c0) / count


def thread_cpu_by_name() -> dict[tuple[str, int], float]:
    """CPU seconds so far of each live thread of this process, by (name, ident)."""
    out = {}
    for thread in threading.enumerate():
        if thread.ident is not None:
            with contextlib.suppress(OSError):  # it ended meanwhile
                out[(thread.name, thread.ident)] = time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
    return out


def thread_cpu_s(prefixes: tuple[str, ...]) -> float:
    """CPU seconds so far of this process's threads whose names start with one of ``prefixes``."""
    return sum(v for (name, _), v in thread_cpu_by_name().items() if name.startswith(prefixes))


@contextlib.contextmanager
def stage_clocks(targets: dict[str, tuple[object, str]]):
    """Thread CPU ns spent in each ``(owner, attribute)`` callable while the block runs
    (wrapped for the block, restored after): where a path's CPU goes, by stage."""
    totals = dict.fromkeys(targets, 0)
    lock = threading.Lock()
    originals = []
    for label, (owner, name) in targets.items():
        original = getattr(owner, name)
        originals.append((owner, name, original))

        def timed(*args, _original=original, _label=label, **kwargs):
            t0 = time.thread_time_ns()
            try:
                return _original(*args, **kwargs)
            finally:
                spent = time.thread_time_ns() - t0
                with lock:
                    totals[_label] += spent

        setattr(owner, name, timed)
    try:
        yield totals
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)


def pool_stages_ms(volume: pathlib.Path, frames: list[np.ndarray], count: int) -> dict:
    """The pool path again with its stages timed (thread CPU ms a frame; the wrappers cost
    ~1 µs a call): the grab copy, the JPEG encode, the record write (staging copy and
    O_DIRECT pwrite), and the rest (checks, checksum, header and entry, queues, wake-ups)."""
    from acquisition.storage.codecs import Encoder
    from acquisition.storage.writer import CameraWriter

    with stage_clocks({"copy": (np, "copyto"), "encode": (Encoder, "encode"),
                       "record_write": (CameraWriter, "_write_record")}) as ns:
        figures = pool_jpeg_cpu_ms(volume, frames, count)
    stages = {k: round(v / 1e6 / count, 3) for k, v in ns.items()}
    stages["rest"] = round(figures["process_ms"] - sum(stages.values()), 3)
    return {"process_ms": round(figures["process_ms"], 3), **stages}


def pool_jpeg_cpu_ms(volume: pathlib.Path, frames: list[np.ndarray], count: int, threads: int = 2,
                     *, copy: bool = True) -> dict:
    """The daemon's encode-and-write path alone: ``frames`` in turn, each copied into a
    page-aligned pool buffer (the grab thread's copy) and submitted to the ``WritePool``
    -> ``CameraWriter`` (JPEG q90, XXH3 checksum, O_DIRECT ring write, index entry), as fast
    as it takes them. CPU ms a frame: the whole process (feeder included), and the pool's
    threads alone. The feeder blocks on a semaphore for a free buffer (the daemon's grab
    thread never waits: it drops with a gap record; a polling feeder would add its own
    wake-ups to the figure). ``copy=False`` submits the frames themselves (no pool buffer is
    written): what encoding straight from the driver's buffer could at most save."""
    from acquisition.local_server.write_pool import BufferPool, FrameJob, WritePool
    from acquisition.storage import CameraWriter, FrameMeta

    class CountedBuffers(BufferPool):
        def __init__(self, shape, n):
            super().__init__(shape, n)
            self.free = threading.Semaphore(n)

        def give(self, buffer):
            super().give(buffer)
            self.free.release()

    folder = pathlib.Path(tempfile.mkdtemp(prefix="oms-bench-pool-", dir=volume))
    ring = RingConfig(mode=StorageMode.RING, encoding=Encoding.JPEG, jpeg_quality=90, ring_bytes=256 << 20,
                      index_entries=1 << 14)
    writer = CameraWriter.create(folder, "cam_1", uuid.uuid4(), ring)
    buffers = CountedBuffers(frames[0].shape, 16)
    pool = WritePool({"cam_1": writer}, threads=threads)
    pool_threads = ("write-", "ring-sync-")
    try:
        c0, p0, m0 = cpu_s(), thread_cpu_s(pool_threads), time.thread_time()
        for i in range(count):
            buffers.free.acquire()
            buffer = buffers.take()
            if copy:
                np.copyto(buffer, frames[i % len(frames)])
            else:  # the bound of encoding from the driver's buffer: the frame itself, no copy
                buffer = frames[i % len(frames)]
            meta = FrameMeta("cam_1", i, i + 1, None, time.monotonic_ns(), 1280, 1024, "Mono8", 1280)
            pool.submit(FrameJob(meta, buffer, buffers))
        pool.drain(60)
        c1, p1, m1 = cpu_s(), thread_cpu_s(pool_threads), time.thread_time()
        committed = pool.stats["cam_1"].committed
    finally:
        pool.close()
        writer.close()
        shutil.rmtree(folder, ignore_errors=True)
    if committed != count:
        raise RuntimeError(f"the write pool committed {committed} of {count} frames")
    return {"process_ms": 1e3 * (c1 - c0) / count, "pool_threads_ms": 1e3 * (p1 - p0) / count,
            "feeder_ms": 1e3 * (m1 - m0) / count}


def jpeg_ratios(volume: pathlib.Path, cameras: int, seconds: float, pool_frames: int = 800,
                whole: dict | None = None) -> dict:
    """The JPEG figures of one code tree, in one process (see the module docstring);
    ``whole``: a JPEG ``run_once`` result already measured (else one is run)."""
    frames = camera_frames()
    hot = [np.ascontiguousarray(frames[0])]
    bare_hot = bare_jpeg_cpu_ms(hot, pool_frames)
    bare_same = bare_jpeg_cpu_ms(frames, pool_frames)
    bare_all = [bare_jpeg_all_threads(frames, pool_frames, POOL_THREADS)]
    pool = pool_jpeg_cpu_ms(volume, frames, pool_frames, threads=POOL_THREADS)
    bare_same = (bare_same + bare_jpeg_cpu_ms(frames, pool_frames)) / 2  # either side of the pool run
    bare_all.append(bare_jpeg_all_threads(frames, pool_frames, POOL_THREADS))
    no_copy = pool_jpeg_cpu_ms(volume, frames, pool_frames, threads=POOL_THREADS, copy=False)
    plain = plain_pool_jpeg_cpu_ms(frames, pool_frames, POOL_THREADS)
    bare_all_ms = float(np.mean(bare_all))
    stages = pool_stages_ms(volume, frames, pool_frames)
    whole = whole or run_once(volume, cameras, "jpeg", seconds)
    out = {
        "load_avg": [round(x, 2) for x in os.getloadavg()],
        "bare_hot_ms": round(bare_hot, 3), "bare_same_frames_ms": round(bare_same, 3),
        "pool_process_ms": round(pool["process_ms"], 3), "pool_threads_ms": round(pool["pool_threads_ms"], 3),
        "pool_feeder_ms": round(pool["feeder_ms"], 3), "pool_stages_ms": stages,
        "ratio_pool_vs_bare_same_frames": round(bare_same / pool["process_ms"], 3),
        "ratio_pool_vs_bare_hot": round(bare_hot / pool["process_ms"], 3),
        "bare_all_threads_ms": round(bare_all_ms, 3), "pool_threads": POOL_THREADS,
        "ratio_pool_vs_bare_all_threads": round(bare_all_ms / pool["process_ms"], 3),
        "pool_without_copy_ms": round(no_copy["process_ms"], 3),
        "plain_thread_pool_ms": round(plain, 3),
        "ratio_plain_thread_pool_vs_bare_same_frames": round(bare_same / plain, 3),
        "ratio_pool_without_copy_vs_bare_same_frames": round(bare_same / no_copy["process_ms"], 3),
        "whole_cameras": whole["cameras"], "whole_lost": whole["lost"],
        "whole_process_ms": whole["cpu_ms_per_frame"], "whole_daemon_threads_ms": whole["daemon_threads_ms_per_frame"],
        "whole_threads_ms": whole["threads_ms_per_frame"],
    }
    out["ratio_process_vs_bare_same_frames"] = round(bare_same / whole["cpu_ms_per_frame"], 3)
    out["ratio_daemon_threads_vs_bare_same_frames"] = round(bare_same / whole["daemon_threads_ms_per_frame"], 3)
    out["ratio_process_vs_bare_hot"] = round(bare_hot / whole["cpu_ms_per_frame"], 3)
    return out


def compare_trees(before: pathlib.Path, args) -> None:
    """The JPEG figures of the code in ``before`` and of this tree, alternately, each in a
    fresh process (the benchmark's harness is this file's in both)."""
    here = pathlib.Path(__file__).resolve().parents[1]
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    for _ in range(args.repeats):
        for label, tree in (("before", before), ("after", here)):
            env = {**os.environ, "PYTHONPATH": str(tree)}
            command = [sys.executable, __file__, "--jpeg-ratios", "--cameras", str(args.cameras[0]),
                       "--seconds", str(args.seconds), "--volume", str(args.volume)]
            result = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
            figures = json.loads(result.stdout.strip().splitlines()[-1])
            runs[label].append(figures)
            print(json.dumps({"tree": label, **figures}), flush=True)
    keys = [k for k in runs["after"][0] if isinstance(runs["after"][0][k], float) and k != "load_avg"]
    summary = {label: {k: round(float(np.median([r[k] for r in rs])), 3) for k in keys} for label, rs in runs.items()}
    print(json.dumps({"medians": summary}, indent=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--cameras", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--encodings", nargs="+", default=["raw", "jpeg"], choices=["raw", "jpeg"])
    parser.add_argument("--volume", type=pathlib.Path, default=pathlib.Path("/var/tmp/oms-bench"))
    parser.add_argument("--jpeg-ratios", action="store_true",
                        help="only the JPEG figures (the whole process at the first --cameras count), as one JSON line")
    parser.add_argument("--before", type=pathlib.Path,
                        help="a checkout of the code to compare with: its JPEG figures and this tree's, alternately")
    parser.add_argument("--repeats", type=int, default=2, help="with --before: runs of each tree")
    args = parser.parse_args()
    args.volume.mkdir(parents=True, exist_ok=True)
    cv2.setNumThreads(1)
    if args.before is not None:
        compare_trees(args.before, args)
        return
    if args.jpeg_ratios:
        print(json.dumps(jpeg_ratios(args.volume, args.cameras[0], args.seconds)), flush=True)
        return
    results = {"cpu_count": os.cpu_count(), "load_avg_at_start": os.getloadavg(), "runs": []}
    for encoding in args.encodings:
        best = None
        for n in args.cameras:
            r = run_once(args.volume, n, encoding, args.seconds)
            print(json.dumps(r), flush=True)
            results["runs"].append(r)
            if not r["zero_loss"]:
                break
            best = n
        results[f"largest_zero_loss_{encoding}"] = best
    jpeg = [r for r in results["runs"] if r["encoding"] == "jpeg" and r["frames_per_cpu_s"]]
    if jpeg:  # the whole-process figure at the camera count that used the least CPU a frame
        best = min(jpeg, key=lambda r: r["cpu_ms_per_frame"])
        results["jpeg"] = jpeg_ratios(args.volume, best["cameras"], args.seconds, whole=best)
    print(json.dumps({k: v for k, v in results.items() if k != "runs"}, indent=1))


if __name__ == "__main__":
    main()
