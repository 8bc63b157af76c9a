"""Pose-stream figures: messages per second and subscriber latency, with one slow subscriber.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/pose_stream_bench.py [--messages 20000] [--rate-hz 1000]

Two runs each, in this order: the baseline with one reading subscriber only, then the
same with a second subscriber that subscribes and never reads (the "slow subscriber").
The reading subscriber is a separate process (``PoseSubscriber``); the publisher is
``PosePublisher`` on loopback TCP, one animal per pose (a ~470-byte message).

- **throughput**: publish ``--messages`` prepared poses as fast as the caller can:
  messages/s published, and received by the reading subscriber, with its losses (gaps
  in ``seq``) and the time one ``publish()`` call takes (encode + send).
- **latency**: publish at ``--rate-hz`` for ``--seconds``; latency is the subscriber's
  receive time minus the pose's publish time (both CLOCK_REALTIME on one host), p50/p99.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np
import zmq

from inference.stream import AnimalPose, PosePublisher, PoseSubscriber


def _animal(index: int) -> AnimalPose:
    positions = index + 0.01 * np.arange(39.0).reshape(13, 3)
    return AnimalPose(0, positions, np.full(13, 0.9), np.full(13, 8))


def _reader(endpoint: str, expected: int, ready: mp.Event, results: mp.Queue) -> None:
    latencies = []
    with PoseSubscriber(endpoint, rcvhwm=100_000) as sub:
        sub.wait_for_meta(timeout_s=10)
        ready.set()
        first = last = None
        try:
            while len(latencies) < expected:
                pose = sub.receive(timeout_s=2.0)
                last = time.perf_counter()
                first = first or last
                latencies.append(pose.latency_ns)
        except TimeoutError:
            pass
        status = sub.status()
    results.put((np.asarray(latencies, dtype=np.int64), status.received, status.lost, first, last))


def _run(messages: int, paced_hz: float | None, slow: bool) -> dict:
    with PosePublisher("tcp://127.0.0.1:0", session="bench") as pub:
        stalled = None
        if slow:
            stalled = zmq.Context.instance().socket(zmq.SUB)
            stalled.setsockopt(zmq.LINGER, 0)
            stalled.setsockopt(zmq.RCVHWM, 10)
            stalled.setsockopt(zmq.RCVBUF, 4096)
            stalled.connect(pub.endpoint)
            stalled.setsockopt(zmq.SUBSCRIBE, b"")
        ctx = mp.get_context("spawn")
        ready, results = ctx.Event(), ctx.Queue()
        reader = ctx.Process(target=_reader, args=(pub.endpoint, messages, ready, results))
        reader.start()
        if not ready.wait(30):
            raise RuntimeError("the reading subscriber did not start")
        deadline = time.monotonic() + 10
        while pub.status().subscriptions < (2 if slow else 1) and time.monotonic() < deadline:
            time.sleep(0.001)
        call_ns = np.empty(messages, dtype=np.int64)
        poses = [[_animal(i)] for i in range(messages)]  # built before the clock starts
        start = time.perf_counter()
        for i in range(messages):
            animals = poses[i]
            t0 = time.perf_counter_ns()
            pub.publish(i, time.time_ns(), animals)
            call_ns[i] = time.perf_counter_ns() - t0
            if paced_hz:
                time.sleep(max(0.0, start + (i + 1) / paced_hz - time.perf_counter()))
        publish_s = time.perf_counter() - start
        latencies, received, lost, first, last = results.get(timeout=60)
        reader.join(timeout=30)
        status = pub.status()
        kept = None
        if stalled is not None:  # what the slow subscriber held on to; the rest was dropped for it alone
            kept = 0
            while stalled.poll(200):
                if stalled.recv_multipart()[0] == b"pose":
                    kept += 1
            stalled.close()
    return {
        "publish_s": publish_s,
        "publish_rate": messages / publish_s,
        "received": received,
        "lost": lost,
        "receive_rate": received / (last - first) if received > 1 and last > first else float("nan"),
        "latency_us": np.percentile(latencies, [50, 99]) / 1e3 if latencies.size else [np.nan, np.nan],
        "call_us": np.percentile(call_ns, [50, 99]) / 1e3,
        "dropped": status.dropped,
        "slow_kept": kept,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20_000)
    parser.add_argument("--rate-hz", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    print(f"pose stream on loopback TCP, one animal a pose; {mp.cpu_count()} CPUs")
    paced = int(args.rate_hz * args.seconds)
    for slow in (False, True):
        label = "with one slow subscriber" if slow else "baseline (no slow subscriber)"
        burst = _run(args.messages, None, slow)
        steady = _run(paced, args.rate_hz, slow)
        print(f"\n{label}")
        print(
            f"  burst {args.messages}: published {burst['publish_rate']:,.0f} msg/s, "
            f"subscriber received {burst['received']} ({burst['receive_rate']:,.0f} msg/s), lost {burst['lost']}, "
            f"sends refused {burst['dropped']}; publish() p50 {burst['call_us'][0]:.1f} us "
            f"p99 {burst['call_us'][1]:.1f} us"
            + (f"; the slow subscriber kept {burst['slow_kept']} of {args.messages}" if slow else "")
        )
        print(
            f"  paced {args.rate_hz:g} Hz x {args.seconds:g} s: latency p50 {steady['latency_us'][0]:.0f} us "
            f"p99 {steady['latency_us'][1]:.0f} us; received {steady['received']}/{paced}, lost {steady['lost']}; "
            f"publish() p50 {steady['call_us'][0]:.1f} us p99 {steady['call_us'][1]:.1f} us"
        )


if __name__ == "__main__":
    main()
