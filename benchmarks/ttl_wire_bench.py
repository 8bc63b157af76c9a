"""Delivery latency of the simulated TTL wire to 3 subscriber processes, against bare PUB/SUB.

Modes, each to ``--subscribers`` processes over ``ipc://``, run **interleaved** in
``--blocks`` blocks (bare, wire, wire-ordinary, bare, ...) so that a load that changes
during the run (this host is shared) falls on every mode alike:

- **bare**: the baseline the issue names, a ZeroMQ PUB/SUB loop with no protocol on top
  and ordinary scheduling: the publisher sends ``time.monotonic_ns()`` at absolute
  deadlines (sleep, then spin the last 200 µs), each subscriber records receive time
  minus send time.
- **wire**: ``trigger.ttl_wire`` as shipped: in a source process of its own (as
  ``oms trigger start --device sim --wire`` runs it) the simulated trigger bus
  (real-time clock) fires the pulses and ``TtlWirePublisher`` puts them on the wire; a
  ``TtlWireReceiver`` in each subscriber process delivers them to a listener; the
  pulse, beacon and receiver threads and both ZeroMQ I/O threads ask for
  ``SCHED_FIFO`` (``trigger.realtime``).
- **wire-ordinary**: the same with ``OMS_REALTIME=0`` on both ends: what the wire's
  own code adds to the bare loop, with the same (ordinary) scheduling as the baseline.

Reported per (pulse, subscriber) pair: **transport** (delivered minus the moment the
publisher sent it: comparable with bare), **source delay** (sent minus the scheduled
edge: the bus thread's wake-up and the publish path) and **lateness** (delivered minus
the scheduled edge: what a camera sees; the goal is p99 <= 0.5 ms on an idle machine).
``--busy-threads N`` runs N pure-Python CPU-bound threads in each source process during
the run (as a local server's other threads would be): they hold the GIL, which a pulse
thread must take at its deadline. ``--gc`` also reports the garbage collections that ran
in the subscriber and source processes during the run. No random input, so nothing to seed; the load shows
in the figures (the load average before and after is printed, and the CPU time the
hypervisor stole from this VM: a stolen CPU stalls real-time threads too).

    .venv/bin/python benchmarks/ttl_wire_bench.py --pulses 1000 --rate 100 --gc
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import multiprocessing as mp
import os
import struct
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection

import numpy as np
import zmq

from trigger import realtime
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import LATENESS_WINDOW, TtlWirePublisher, TtlWireReceiver

STAMP = struct.Struct("<q")
END = b"end"
SPIN_NS = 200_000
MODES = ("bare", "wire", "wire-ordinary")


def _steal_s() -> float | None:
    """CPU time the hypervisor took from this VM's CPUs so far (``/proc/stat`` steal), summed."""
    try:
        with open("/proc/stat") as stat:
            fields = stat.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class BusyThreads:
    """``count`` threads that only compute in Python (they hold the GIL whenever they run)."""

    def __init__(self, count: int) -> None:
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._spin, name=f"busy-{k}", daemon=True) for k in range(count)]

    def _spin(self) -> None:
        total = 0
        while not self._stop.is_set():
            for k in range(1000):
                total += k * k

    def __enter__(self) -> BusyThreads:
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join()


class GcPauses:
    """Every collection in this process while installed: (generation, pause ns)."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, int]] = []
        self._started = 0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._started = time.monotonic_ns()
        else:
            self.pauses.append((info["generation"], time.monotonic_ns() - self._started))

    def __enter__(self) -> GcPauses:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *exc_info: object) -> None:
        gc.callbacks.remove(self)


def _bare_subscriber(endpoint: str, pipe: Connection) -> None:
    context = zmq.Context()
    sock = context.socket(zmq.SUB)
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    sock.connect(endpoint)
    latencies: list[int] = []
    while True:
        data = sock.recv()
        now = time.monotonic_ns()
        if data == END:
            break
        latencies.append(now - STAMP.unpack(data)[0])
    pipe.send(np.array(latencies, dtype=np.int64))
    sock.close(0)
    context.term()


def _wire_subscriber(endpoint: str, pulses: int, pipe: Connection) -> None:
    with GcPauses() as pauses, TtlWireReceiver(endpoint) as receiver:
        receiver.wait_connected(30.0)
        pipe.send("connected")
        receiver.wait_for_pulses(pulses, 60.0 + pulses / 10)
        lateness, transport = receiver.recent_timings()
        stats = receiver.stats()
    pipe.send((lateness, transport, stats, pauses.pauses))


def _start(target, *args) -> tuple[mp.Process, Connection]:
    parent, child = mp.get_context("spawn").Pipe()
    process = mp.get_context("spawn").Process(target=target, args=(*args, child), daemon=True)
    process.start()
    return process, parent


@contextlib.contextmanager
def _realtime_env(on: bool) -> Iterator[None]:
    """``OMS_REALTIME=0`` for what starts inside (threads of this process, child processes)."""
    old = os.environ.get(realtime.ENV)
    if not on:
        os.environ[realtime.ENV] = "0"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(realtime.ENV, None)
        else:
            os.environ[realtime.ENV] = old


class BareLoop:
    """The baseline: XPUB (only to know when every subscriber is in) and plain SUBs."""

    def __init__(self, endpoint: str, subscribers: int) -> None:
        self.context = zmq.Context()
        self.sock = self.context.socket(zmq.XPUB)
        self.sock.setsockopt(zmq.XPUB_VERBOSE, 1)  # every subscription, not just the first per topic
        self.sock.bind(endpoint)
        self.children = [_start(_bare_subscriber, endpoint) for _ in range(subscribers)]
        joined = 0
        while joined < subscribers:
            if self.sock.recv()[:1] == b"\x01":
                joined += 1

    def block(self, pulses: int, rate_hz: float) -> None:
        period_ns = round(1e9 / rate_hz)
        t0 = time.monotonic_ns() + period_ns
        for k in range(pulses):
            deadline = t0 + k * period_ns
            remaining = deadline - time.monotonic_ns()
            if remaining > SPIN_NS:
                time.sleep((remaining - SPIN_NS) / 1e9)
            while time.monotonic_ns() < deadline:
                pass
            self.sock.send(STAMP.pack(time.monotonic_ns()))

    def finish(self) -> np.ndarray:
        self.sock.send(END)
        results = [pipe.recv() for _, pipe in self.children]
        for process, _ in self.children:
            process.join()
        self.sock.close(0)
        self.context.term()
        return np.concatenate(results)


@dataclass
class WireResult:
    lateness: np.ndarray
    transport: np.ndarray
    received: int = 0
    missed: int = 0
    stale: int = 0
    bus_detail: str = ""
    realtime: bool = False
    gc_pauses: list[tuple[int, int]] = field(default_factory=list)  # subscriber processes
    source_gc_pauses: list[tuple[int, int]] = field(default_factory=list)


def _wire_source(endpoint: str, subscribers: int, busy_threads: int, pipe: Connection) -> None:
    """The pulse source in a process of its own, as ``oms trigger start --device sim --wire``
    runs it: the sim bus on a publisher; one block of pulses per ``(pulses, rate_hz)`` asked."""
    bus = SimulatedTriggerBus()
    with GcPauses() as pauses, TtlWirePublisher(endpoint) as publisher, publisher.attach(bus):
        pipe.send(realtime.available())
        pipe.send(publisher.wait_for_subscribers(subscribers, 30.0))
        with BusyThreads(busy_threads):
            pauses.pauses.clear()  # set-up is not the run
            while (command := pipe.recv()) != "end":
                pulses, rate_hz = command
                bus.configure(TriggerConfig(rate_hz=rate_hz))
                bus.arm()
                bus.start(pulses)
                bus.wait_until_stopped(60.0 + pulses / rate_hz)
                pipe.send(bus.status().detail)
    bus.close()
    pipe.send(pauses.pauses)


class WireLoop:
    """The sim bus on a TtlWirePublisher in one process, TtlWireReceivers in others."""

    def __init__(self, endpoint: str, subscribers: int, total_pulses: int, use_realtime: bool, busy_threads: int) -> None:
        with _realtime_env(use_realtime):  # the child processes inherit it
            self.source, self.source_pipe = _start(_wire_source, endpoint, subscribers, busy_threads)
            self.realtime = self.source_pipe.recv()
            self.children = [_start(_wire_subscriber, endpoint, total_pulses) for _ in range(subscribers)]
        for _, pipe in self.children:
            assert pipe.recv() == "connected"
        assert self.source_pipe.recv() is True, "the subscribers did not join the wire"
        self.details: list[str] = []

    def block(self, pulses: int, rate_hz: float) -> None:
        self.source_pipe.send((pulses, rate_hz))
        self.details.append(self.source_pipe.recv())

    def finish(self) -> WireResult:
        results = [pipe.recv() for _, pipe in self.children]
        for process, _ in self.children:
            process.join()
        self.source_pipe.send("end")
        source_gc = self.source_pipe.recv()
        self.source.join()
        return WireResult(
            lateness=np.concatenate([r[0] for r in results]),
            transport=np.concatenate([r[1] for r in results]),
            received=sum(r[2].received for r in results),
            missed=sum(r[2].missed for r in results),
            stale=sum(r[2].stale for r in results),
            bus_detail="; ".join(self.details),
            realtime=self.realtime,
            gc_pauses=[pause for r in results for pause in r[3]],
            source_gc_pauses=source_gc,
        )


def _summary(name: str, values_ns: np.ndarray) -> str:
    p50, p99 = np.percentile(values_ns, [50, 99]) / 1e3
    return f"{name:<34} n={values_ns.size:6d}  p50 {p50:8.1f} us  p99 {p99:8.1f} us  max {values_ns.max() / 1e3:8.1f} us"


def _gc_summary(name: str, pauses: list[tuple[int, int]]) -> str:
    if not pauses:
        return f"{name}: no collection"
    by_generation = {g: [ns for gen, ns in pauses if gen == g] for g in sorted({g for g, _ in pauses})}
    return f"{name}: " + ", ".join(
        f"gen{g} x{len(ns)} max {max(ns) / 1e3:.1f} us" for g, ns in by_generation.items()
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pulses", type=int, default=1000, help="per mode")
    parser.add_argument("--rate", type=float, default=100.0, help="Hz")
    parser.add_argument("--subscribers", type=int, default=3)
    parser.add_argument("--blocks", type=int, default=5, help="the modes alternate in this many blocks")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    parser.add_argument("--gc", action="store_true", help="report garbage collections during the run")
    parser.add_argument("--busy-threads", type=int, default=0, help="CPU-bound Python threads in the source process")
    args = parser.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = sorted(set(modes) - set(MODES))
    if unknown or not modes:
        parser.error(f"--modes: unknown {', '.join(unknown) or '(none given)'}; expected some of {', '.join(MODES)}")
    if not 1 <= args.pulses <= LATENESS_WINDOW:
        parser.error(f"--pulses must be 1..{LATENESS_WINDOW} (a receiver keeps that many samples), got {args.pulses}")
    if not 1 <= args.blocks <= args.pulses:
        parser.error(f"--blocks must be 1..--pulses, got {args.blocks}")
    sizes = [len(part) for part in np.array_split(np.arange(args.pulses), args.blocks)]
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs); "
          f"real-time scheduling available: {realtime.available()}; {args.busy_threads} busy threads "
          "in each source process")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="ttl-wire-bench-") as folder, GcPauses() as source_gc:
        started = time.monotonic()
        steal_before = _steal_s()
        loops: dict[str, BareLoop | WireLoop] = {}
        for mode in modes:
            endpoint = f"ipc://{folder}/{mode}"
            loops[mode] = (
                BareLoop(endpoint, args.subscribers)
                if mode == "bare"
                else WireLoop(endpoint, args.subscribers, args.pulses, mode == "wire", args.busy_threads)
            )
        source_gc.pauses.clear()  # set-up (spawning, imports) is not the run
        with BusyThreads(args.busy_threads):
            for size in sizes:
                for mode in modes:
                    loops[mode].block(size, args.rate)
        results = {mode: loop.finish() for mode, loop in loops.items()}
        elapsed = time.monotonic() - started
        steal_after = _steal_s()
    print(
        f"{args.pulses} pulses per mode at {args.rate:g} Hz to {args.subscribers} subscriber processes over ipc, "
        f"modes interleaved in {args.blocks} blocks ({elapsed:.1f} s)"
    )
    bare = results.get("bare")
    if isinstance(bare, np.ndarray):
        print(_summary("bare PUB/SUB (baseline)", bare))
    for mode in ("wire", "wire-ordinary"):
        wire = results.get(mode)
        if not isinstance(wire, WireResult):
            continue
        print(f"{mode} (real-time {'granted' if wire.realtime else 'off'}): received {wire.received}, "
              f"missed {wire.missed}, stale {wire.stale}")  # fmt: skip
        print(_summary(f"  {mode} transport (sent->delivered)", wire.transport))
        print(_summary(f"  {mode} source (edge->sent)", wire.lateness - wire.transport))
        print(_summary(f"  {mode} lateness (edge->delivered)", wire.lateness))
        print(f"  {mode} bus thread wake-up per block: {wire.bus_detail}")
        if isinstance(bare, np.ndarray):
            bare_p50, bare_p99 = np.percentile(bare, [50, 99])
            t50, t99 = np.percentile(wire.transport, [50, 99])
            l99 = np.percentile(wire.lateness, 99)
            print(f"  {mode}: transport / bare p50 {t50 / bare_p50:.2f}x, p99 {t99 / bare_p99:.2f}x; "
                  f"lateness p99 / bare p99 {l99 / bare_p99:.2f}x; "
                  f"goal lateness p99 <= 500 us: {'met' if l99 <= 500_000 else 'NOT met'}")  # fmt: skip
        if args.gc:
            print("  " + _gc_summary(f"{mode} GC in the subscriber processes", wire.gc_pauses))
            print("  " + _gc_summary(f"{mode} GC in the source process", wire.source_gc_pauses))
    if args.gc and "bare" in modes:
        print(_gc_summary("bare GC in the source process", source_gc.pauses))
    if steal_before is not None and steal_after is not None:
        # a VM whose host throttles it stalls every thread, real-time ones included
        print(f"CPU steal by the hypervisor during the run: {(steal_after - steal_before) * 1e3:.0f} ms "
              f"over {elapsed:.1f} s x {os.cpu_count()} CPUs")  # fmt: skip
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
