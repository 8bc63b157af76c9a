"""Delivery latency of the simulated TTL wire to 3 subscriber processes, against bare PUB/SUB.

Two runs, one after the other, in the same invocation, each to ``--subscribers``
processes over ``ipc://``:

- **bare**: the baseline the issue names, a ZeroMQ PUB/SUB loop with no protocol on top:
  the publisher sends ``time.monotonic_ns()`` at absolute deadlines, each subscriber
  records receive time minus send time.
- **wire**: ``trigger.ttl_wire``: the simulated trigger bus (real-time clock) fires
  ``--pulses`` pulses at ``--rate``, ``TtlWirePublisher`` puts them on the wire, and a
  ``TtlWireReceiver`` in each subscriber process delivers them to a listener. Reported
  per pulse: **lateness** (delivered minus the scheduled edge time: what a camera sees,
  the bus's own wake-up lateness included) and **transport** (delivered minus the
  moment the publisher sent it: comparable with the bare loop).

Percentiles are over every (pulse, subscriber) pair. Goal: wire lateness p99 <= 0.5 ms on
an otherwise idle machine. No random input, so nothing to seed; the load of the host
shows in the figures (run ``uptime`` beside it).

    .venv/bin/python benchmarks/ttl_wire_bench.py --pulses 1000 --rate 100
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import struct
import tempfile
import time
from multiprocessing.connection import Connection

import numpy as np
import zmq

from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import TtlWirePublisher, TtlWireReceiver

STAMP = struct.Struct("<q")
END = b"end"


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
    lateness: list[int] = []
    with TtlWireReceiver(endpoint) as receiver:
        receiver.subscribe(lambda pulse: lateness.append(pulse.lateness_ns))
        receiver.wait_connected(30.0)
        pipe.send("connected")
        receiver.wait_for_pulses(pulses, 60.0 + pulses / 10)
        stats = receiver.stats()
    pipe.send((np.array(lateness, dtype=np.int64), stats))


def _start(target, *args) -> tuple[mp.Process, Connection]:
    parent, child = mp.get_context("spawn").Pipe()
    process = mp.get_context("spawn").Process(target=target, args=(*args, child), daemon=True)
    process.start()
    return process, parent


def run_bare(endpoint: str, subscribers: int, pulses: int, rate_hz: float) -> np.ndarray:
    context = zmq.Context()
    sock = context.socket(zmq.XPUB)  # XPUB only to know when every subscriber is in
    sock.setsockopt(zmq.XPUB_VERBOSE, 1)  # every subscription, not just the first per topic
    sock.bind(endpoint)
    children = [_start(_bare_subscriber, endpoint) for _ in range(subscribers)]
    joined = 0
    while joined < subscribers:
        if sock.recv()[:1] == b"\x01":
            joined += 1
    period_ns = round(1e9 / rate_hz)
    t0 = time.monotonic_ns() + period_ns
    for k in range(pulses):
        deadline = t0 + k * period_ns
        remaining = deadline - time.monotonic_ns()
        if remaining > 200_000:
            time.sleep((remaining - 200_000) / 1e9)
        while time.monotonic_ns() < deadline:
            pass
        sock.send(STAMP.pack(time.monotonic_ns()))
    sock.send(END)
    results = [pipe.recv() for _, pipe in children]
    for process, _ in children:
        process.join()
    sock.close(0)
    context.term()
    return np.concatenate(results)


def run_wire(endpoint: str, subscribers: int, pulses: int, rate_hz: float) -> tuple[np.ndarray, list, str]:
    bus = SimulatedTriggerBus()
    with TtlWirePublisher(endpoint) as publisher, publisher.attach(bus):
        children = [_start(_wire_subscriber, endpoint, pulses) for _ in range(subscribers)]
        for _, pipe in children:
            assert pipe.recv() == "connected"
        assert publisher.wait_for_subscribers(subscribers, 30.0)
        bus.configure(TriggerConfig(rate_hz=rate_hz))
        bus.arm()
        bus.start(pulses)
        bus.wait_until_stopped(60.0 + pulses / rate_hz)
        results = [pipe.recv() for _, pipe in children]
        for process, _ in children:
            process.join()
    detail = bus.status().detail
    bus.close()
    return np.concatenate([r[0] for r in results]), [r[1] for r in results], detail


def _summary(name: str, values_ns: np.ndarray) -> str:
    p50, p99 = np.percentile(values_ns, [50, 99]) / 1e3
    return f"{name:<28} n={values_ns.size:6d}  p50 {p50:8.1f} us  p99 {p99:8.1f} us  max {values_ns.max() / 1e3:8.1f} us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pulses", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=100.0, help="Hz")
    parser.add_argument("--subscribers", type=int, default=3)
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    with tempfile.TemporaryDirectory(prefix="ttl-wire-bench-") as folder:
        started = time.monotonic()
        bare = run_bare(f"ipc://{folder}/bare", args.subscribers, args.pulses, args.rate)
        lateness, stats, bus_detail = run_wire(f"ipc://{folder}/wire", args.subscribers, args.pulses, args.rate)
        elapsed = time.monotonic() - started
    transport = np.array([s.transport_p50_ns for s in stats])
    print(f"{args.pulses} pulses at {args.rate:g} Hz to {args.subscribers} subscriber processes over ipc ({elapsed:.1f} s)")
    print(_summary("bare PUB/SUB (baseline)", bare))
    print(_summary("wire: lateness vs edge", lateness))
    print(
        "wire: transport, per process: p50 "
        + ", ".join(f"{s.transport_p50_ns / 1e3:.1f}" for s in stats)
        + " us; p99 "
        + ", ".join(f"{s.transport_p99_ns / 1e3:.1f}" for s in stats)
        + " us (last 4096 pulses each)"
    )
    print(f"wire: the bus's own wake-up ({bus_detail}) is part of the lateness")
    print(f"wire: received {sum(s.received for s in stats)}, missed {sum(s.missed for s in stats)}, stale {sum(s.stale for s in stats)}")
    bare_p50, bare_p99 = np.percentile(bare, [50, 99])
    wire_p50, wire_p99 = np.percentile(lateness, [50, 99])
    print(
        f"ratio wire lateness / bare: p50 {wire_p50 / bare_p50:.2f}x, p99 {wire_p99 / bare_p99:.2f}x; "
        f"wire transport p50 / bare p50: {np.median(transport) / bare_p50:.2f}x; "
        f"goal wire p99 <= 500 us: {'met' if wire_p99 <= 500_000 else 'NOT met'}"
    )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
