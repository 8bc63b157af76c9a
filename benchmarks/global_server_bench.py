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
   Also the codec alone: encode and decode microseconds per telemetry message and per small
   request, and telemetry sent through ``ControlClient.send`` (the Python client's own
   queue, thousands of sends at once). ``--repeat N`` runs this part N times and prints
   every figure's median (the machine is shared: one run is noise).
3. Sync-health cost per trigger index at 62 cameras (benchmarks/sync_health_bench.py).
4. With ``--soak-pulses N`` (432,000 = 4 h at 30 Hz), that bench's accelerated soak.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/global_server_bench.py [--hosts 6]
        [--cameras-per-host 11] [--sessions 3] [--messages 50000] [--soak-pulses 0]
        [--repeat 3] [--skip-sessions] [--skip-sync-cost]

Fixed seed (sync-health part); the rest is timing of real processes on this machine.
"""

from __future__ import annotations

import argparse
import contextlib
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


def codec_timings(rounds: int = 2000) -> dict[str, float]:
    """Microseconds per encode and per decode, telemetry (11 cameras) and a small request."""
    telemetry = _telemetry("local1")
    small = m.SessionsList()
    out = {}
    for label, message in (("telemetry", telemetry), ("small request", small)):
        data = encode(message, id=1)
        decode_envelope(data)  # warm
        t = time.perf_counter()
        for _ in range(rounds):
            encode(message, id=1)
        out[f"encode {label} us"] = (time.perf_counter() - t) / rounds * 1e6
        t = time.perf_counter()
        for _ in range(rounds):
            decode_envelope(data)
        out[f"decode {label} us"] = (time.perf_counter() - t) / rounds * 1e6
    return out


def control_rate(messages: int) -> dict[str, float]:
    """A registered host's one-way telemetry, from a bare DEALER (so the figure is the
    server's, not a Python client's send path), then request/reply round trips, then the
    same telemetry through a ControlClient (its queue and I/O thread included)."""
    out: dict[str, float] = {}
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
                out["telemetry /s"] = messages / (time.perf_counter() - t)
                n_req = max(1000, messages // 20)
                t = time.perf_counter()
                for k in range(n_req):
                    sock.send(encode(m.SessionsList(), id=3 + k))
                    _reply_to(sock, 3 + k)
                out["round trips /s"] = n_req / (time.perf_counter() - t)
                small = encode(m.SessionsList(), id=10**9)
                window = 200  # in flight at once: under the handler queue and the sockets' HWM
                t = time.perf_counter()
                for _ in range(messages // window):
                    for _ in range(window):
                        sock.send(small)
                    got = 0
                    while got < window:  # same id on all: correlation is not the point here
                        got += decode_envelope(sock.recv()).reply_to == 10**9
                out["small requests /s"] = (messages // window * window) / (time.perf_counter() - t)
                out["client telemetry /s"] = _client_telemetry_rate(rig.endpoints.control, messages)
                stats = c.server.stats()
            finally:
                sock.close(0)
                ctx.term()
    out["bare pyzmq /s"] = bare_zmq_rate(messages, len(data))
    print(
        f"  received {stats.received}, errors {dict(stats.errors_sent)}, handler failures {stats.handler_failures}"
        f"  ({len(data)} B telemetry, {len(small)} B request)"
    )
    return out


def _client_telemetry_rate(endpoint: str, messages: int) -> float:
    """Telemetry from a ControlClient: every send queued at once, then a request behind them.
    (The host is unregistered on this connection, so the server decodes and drops them.)"""
    from global_server.protocol.control import ControlClient, ControlTimeout

    client = ControlClient(endpoint, name="bench-client")
    try:
        client.wait_for_server(10)
        message = _telemetry("local2")
        t = time.perf_counter()
        for _ in range(messages):
            client.send(message)
        client.request(m.SessionsList(), timeout_s=20)
        return messages / (time.perf_counter() - t)
    except zmq.Again:
        print("  ControlClient.send raised zmq.Again (its wake-up socket was full)")
        return float("nan")
    except ControlTimeout:
        print("  ControlClient: the request behind the sends got no reply (a message was lost)")
        return float("nan")
    finally:
        with contextlib.suppress(zmq.Again):  # the same fault, in close (before issue 12's fix)
            client.close()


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
    parser.add_argument("--skip-sync-cost", action="store_true")
    parser.add_argument("--repeat", type=int, default=3, help="runs of part 2; medians are printed")
    args = parser.parse_args()
    logging.getLogger("global_server.controller").setLevel(
        logging.ERROR
    )  # host-lost alerts at teardown
    if not args.skip_sessions:
        print("== 1. session start and stop ==")
        session_timings(args.hosts, args.cameras_per_host, args.sessions)
    print("== 2. control messages ==")
    runs = []
    for _ in range(args.repeat):
        figures = codec_timings()
        figures.update(control_rate(args.messages))
        runs.append(figures)
    for key in runs[0]:
        values = [r[key] for r in runs]  # nan: that run failed (printed above)
        shown = ", ".join(f"{v:.1f}" if v < 1000 else f"{v:.0f}" for v in values)
        print(f"  {key:<24} median {statistics.median(values):10.1f}   ({shown})")
    median = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    print(
        f"  telemetry vs bare pyzmq: ratio {median['telemetry /s'] / median['bare pyzmq /s']:.2f}"
        f" (goal: telemetry and small requests >= 10,000/s)"
    )
    if args.skip_sync_cost:
        return
    print("== 3. sync-health cost per trigger index, 62 cameras ==")
    for key, value in sync_health_bench.per_index_cost(62, args.cost_seconds, seed=1).items():
        print(f"  {key}: {value}")
    if args.soak_pulses:
        print(f"== 4. accelerated soak, {args.soak_pulses} pulses ==")
        sync_health_bench.soak(args.soak_pulses, args.soak_cameras, False)


if __name__ == "__main__":
    main()
