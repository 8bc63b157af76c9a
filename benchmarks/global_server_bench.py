"""The global server's figures (issue: sessions across local servers).

1. Session start -> first pulse, and session stop -> merged manifest, with ``--hosts``
   (6) simulated local-server processes x ``--cameras-per-host`` (11) simulated cameras
   (acquisition/local_server/sim_local_server.py: the control and sync plane of a host,
   no pixels), ``--sessions`` times. "First pulse" is the first sync record at the
   global server (the pulse went out, a camera filed it, its host reported it);
   "start -> trigger" is until the trigger host acknowledged ``trigger_start``.
2. Control messages per second the global server handles (goal >= 10,000/s): one-way
   ``telemetry`` messages of one 11-camera host, handled (decoded, validated, stored),
   counted until a following ``status`` request is answered (they are handled in order);
   and request/reply round trips of one client. Baseline in the same run: the same bytes
   through a bare pyzmq DEALER -> ROUTER, counted on arrival (no decoding, no handler).
3. Sync-health cost per trigger index at 62 cameras (benchmarks/sync_health_bench.py).
4. With ``--soak-pulses N`` (432,000 = 4 h at 30 Hz), that bench's accelerated soak.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/global_server_bench.py [--hosts 6]
        [--cameras-per-host 11] [--sessions 3] [--messages 50000] [--soak-pulses 0]

Fixed seed (sync-health part); the rest is timing of real processes on this machine.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import statistics
import sys
import tempfile
import threading
import time

import zmq

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import sync_health_bench

from global_server.controller import SessionController
from global_server.protocol import messages as m
from global_server.protocol.codec import decode_envelope, encode
from global_server.session_state import SessionState
from global_server.sim_studio import SimStudio, load_sim_rig


def session_timings(hosts: int, per_host: int, sessions: int) -> None:
    with tempfile.TemporaryDirectory(prefix="oms-gs-bench-") as folder:
        rig = load_sim_rig(folder, hosts * per_host, hosts, skew_alarm_ms=3.0)
        with SessionController(rig, pathlib.Path(folder) / "global") as c, SimStudio(rig):
            t = time.monotonic()
            assert c.wait_for_hosts(60), "hosts did not register"
            print(
                f"{hosts} local-server processes x {per_host} cameras registered in {time.monotonic() - t:.2f} s"
            )
            to_trigger, to_first, to_manifest = [], [], []
            for i in range(sessions):
                t0 = time.monotonic_ns()
                c.start(m.SessionStart(f"bench-{i}", duration_s=600))
                to_trigger.append((c.timings()["started_ns"] - t0) / 1e6)
                while c.timings()["first_record_ns"] is None:
                    time.sleep(
                        0.001
                    )  # polling the controller's own clock stamp: the measurement loop
                to_first.append((c.timings()["first_record_ns"] - t0) / 1e6)
                time.sleep(2.0)  # two seconds of recording
                t1 = time.monotonic_ns()
                state = c.stop()
                to_manifest.append((time.monotonic_ns() - t1) / 1e6)
                assert state.state == "finalized", state
                assert c.session_state is SessionState.FINALIZED
                report = c.report(f"bench-{i}")
                print(
                    f"  session {i}: {report['frames_received']}/{report['frames_expected']} frames, {report['gaps']} gaps"
                )
    for label, values in (("start -> trigger started", to_trigger), ("start -> first pulse at the global server", to_first),
                          ("stop -> merged manifest written", to_manifest)):  # fmt: skip
        print(
            f"{label:<44} median {statistics.median(values):7.1f} ms  (min {min(values):.1f}, max {max(values):.1f}, n={len(values)})"
        )


def _telemetry(host: str) -> m.Telemetry:
    cams = tuple(
        m.CameraTelemetry(f"cam_{i}", 1000, 30.0, 0, 0, 999, 0, "ok") for i in range(1, 12)
    )
    return m.Telemetry(
        host, time.monotonic_ns(), "s", "recording", cams, 100.0, 0.5, 10.0, 20.0, "synchronised"
    )


def control_rate(messages: int) -> None:
    """A registered host's one-way telemetry, from a bare DEALER (so the figure is the
    server's, not a Python client's send path), then request/reply round trips."""
    with tempfile.TemporaryDirectory(prefix="oms-gs-bench-") as folder:
        rig = load_sim_rig(folder, 11, 1)
        with SessionController(rig, pathlib.Path(folder) / "global") as c:
            ctx = zmq.Context()
            sock = ctx.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 0)
            sock.connect(rig.endpoints.control)
            try:
                sock.send(
                    encode(
                        m.Register("local1", c.version, tuple(f"cam_{i}" for i in range(1, 12)), 1),
                        id=1,
                    )
                )
                _reply_to(
                    sock, 1
                )  # (the server also asks a new peer for its status: left unanswered)
                data = encode(_telemetry("local1"))
                t = time.perf_counter()
                for _ in range(messages):
                    sock.send(data)
                sock.send(
                    encode(m.SessionsList(), id=2)
                )  # answered after every telemetry message was handled
                _reply_to(sock, 2)
                one_way = messages / (time.perf_counter() - t)
                n_req = max(1000, messages // 20)
                t = time.perf_counter()
                for k in range(n_req):
                    sock.send(encode(m.SessionsList(), id=3 + k))
                    _reply_to(sock, 3 + k)
                round_trips = n_req / (time.perf_counter() - t)
                small = encode(m.SessionsList(), id=10**9)
                window = 200  # in flight at once: under the handler queue and the sockets' HWM
                t = time.perf_counter()
                for _ in range(messages // window):
                    for _ in range(window):
                        sock.send(small)
                    got = 0
                    while got < window:  # same id on all: correlation is not the point here
                        got += decode_envelope(sock.recv()).reply_to == 10**9
                pipelined = (messages // window * window) / (time.perf_counter() - t)
                stats = c.server.stats()
            finally:
                sock.close(0)
                ctx.term()
    baseline = bare_zmq_rate(messages, len(data))
    print(
        f"telemetry messages handled by the global server: {one_way:9.0f} /s  ({len(data)} B each, goal >= 10,000/s)"
    )
    print(
        f"small requests (sessions_list), 200 in flight: {pipelined:7.0f} /s  ({len(small)} B each)"
    )
    print(f"request/reply round trips, one client:            {round_trips:9.0f} /s")
    print(
        f"baseline, bare pyzmq DEALER->ROUTER, same bytes:   {baseline:9.0f} /s  (ratio {one_way / baseline:.2f})"
    )
    print(
        f"  server counters: received {stats.received}, errors {dict(stats.errors_sent)}, handler failures {stats.handler_failures}"
    )


def _reply_to(sock: zmq.Socket, request_id: int) -> None:
    while decode_envelope(sock.recv()).reply_to != request_id:
        pass  # heartbeats and others: not the reply


def bare_zmq_rate(messages: int, size: int) -> float:
    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    dealer = ctx.socket(zmq.DEALER)
    dealer.connect(f"tcp://127.0.0.1:{port}")
    payload = b"x" * size
    got = threading.Event()

    def receive() -> None:
        for _ in range(messages):
            router.recv_multipart()
        got.set()

    thread = threading.Thread(target=receive)
    dealer.send(payload)  # connect first
    router.recv_multipart()
    thread.start()
    t = time.perf_counter()
    for _ in range(messages):
        dealer.send(payload)
    got.wait()
    rate = messages / (time.perf_counter() - t)
    thread.join()
    dealer.close(0)
    router.close(0)
    ctx.term()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hosts", type=int, default=6)
    parser.add_argument("--cameras-per-host", type=int, default=11)
    parser.add_argument("--sessions", type=int, default=3)
    parser.add_argument("--messages", type=int, default=50_000)
    parser.add_argument("--cost-seconds", type=int, default=30)
    parser.add_argument("--soak-pulses", type=int, default=0)
    parser.add_argument("--soak-cameras", type=int, default=11)
    parser.add_argument("--skip-sessions", action="store_true")
    args = parser.parse_args()
    logging.getLogger("global_server.controller").setLevel(
        logging.ERROR
    )  # host-lost alerts at teardown
    if not args.skip_sessions:
        print("== 1. session start and stop ==")
        session_timings(args.hosts, args.cameras_per_host, args.sessions)
    print("== 2. control messages ==")
    control_rate(args.messages)
    print("== 3. sync-health cost per trigger index, 62 cameras ==")
    for key, value in sync_health_bench.per_index_cost(62, args.cost_seconds, seed=1).items():
        print(f"  {key}: {value}")
    if args.soak_pulses:
        print(f"== 4. accelerated soak, {args.soak_pulses} pulses ==")
        sync_health_bench.soak(args.soak_pulses, args.soak_cameras, False)


if __name__ == "__main__":
    main()
