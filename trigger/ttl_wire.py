"""The simulated TTL wire: one pulse source's pulses, fanned out to other processes.

On a rig one coax cable carries the generator's TTL pulses to every camera's Line0. In
the simulated studio the pulse source (the sim bus, or a serial emulator's output) runs
in one process and the cameras in the local-server processes, so this module carries
each pulse as a small message over ZeroMQ PUB/SUB (``ipc://`` or TCP loopback):

- :class:`TtlWirePublisher` binds, takes pulses from any source (``attach(source)``) or
  by ``publish(pulse)``, and sends each one with its index and **scheduled** edge time.
  It also sends a beacon every ``beacon_interval_s`` (idle or not), so a receiver knows
  the wire is alive and how many pulses the current run has had (a missed last pulse is
  still seen). It is an XPUB: ``wait_for_subscribers(n)`` is the handshake before a
  run, never a sleep.
- :class:`TtlWireReceiver` connects, and delivers :class:`~trigger.observe.Pulse`\\ s
  ``(index, edge_time_ns, delivered_ns)`` to listeners (``subscribe(listener)``), in
  order, on its own thread. A pulse that does not arrive is a missed pulse at that
  camera, exactly as a broken cable would be: the receiver counts index gaps (and tells
  ``subscribe_missed`` listeners), never invents the pulse. Late pulses are delivered
  late but stamped with their scheduled edge time; ``stats()`` says how late.

A message is 36 bytes, little-endian (``_WIRE``): magic ``b"OMST"``, wire version,
kind (1 pulse, 2 beacon), two pad bytes, run number (uint32, +1 each time the source's
index restarts), index (int64; a beacon carries the pulses published in the run so
far), edge time (int64 ns, the source's clock), sent time (int64 ns, the publisher's
``time.monotonic_ns``). Edge and delivered times compare across processes only on one
machine (one ``CLOCK_MONOTONIC``), which is where the simulated wire runs.

``python -m trigger.ttl_wire listen ENDPOINT --pulses N`` receives N pulses in a
process of its own and prints the statistics as JSON (tests and operators).
"""

from __future__ import annotations

import argparse
import json
import logging
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import zmq

from trigger import realtime
from trigger.observe import EventSource, Listeners, Pulse, PulseListener, Subscription

logger = logging.getLogger(__name__)

WIRE_VERSION = 1
_MAGIC = b"OMST"
_WIRE = struct.Struct("<4sBBxxIqqq")
KIND_PULSE = 1
KIND_BEACON = 2
DEFAULT_BEACON_S = 0.2
LATENESS_WINDOW = 4096  # the newest deliveries that the lateness percentiles are taken over
HWM = 10_000  # ~5 min of pulses at 30 Hz queued for a stalled subscriber before they drop
_RECEIVE_TIMEOUT_MS = 50  # how long the receiver thread may block before it looks at close()


class TtlWireError(RuntimeError):
    """A wire that cannot be set up (bad endpoint, address in use)."""


@dataclass(frozen=True)
class MissedPulses:
    """Pulses ``first_index..last_index`` (inclusive) of ``run`` never arrived here."""

    run: int
    first_index: int
    last_index: int

    @property
    def count(self) -> int:
        return self.last_index - self.first_index + 1


@dataclass(frozen=True)
class TtlWireStats:
    """A receiver's snapshot. Lateness = delivered - scheduled edge; transport = delivered - sent."""

    received: int  # pulses delivered to listeners
    missed: int  # pulses whose index was skipped (gaps), over every run
    runs: int  # runs seen (the source restarted its index)
    run: int | None  # the current run number, None before the first message
    last_index: int | None  # the newest pulse index delivered in the current run
    stale: int  # duplicates or out-of-order pulses dropped (never delivered twice)
    malformed: int  # messages that were not TTL-wire messages
    publisher_alive: bool  # a message (pulse or beacon) arrived within the alive timeout
    lateness_p50_ns: int | None
    lateness_p99_ns: int | None
    lateness_max_ns: int | None  # over the whole life of the receiver
    transport_p50_ns: int | None
    transport_p99_ns: int | None


def _pack(kind: int, run: int, index: int, edge_time_ns: int) -> bytes:
    return _WIRE.pack(_MAGIC, WIRE_VERSION, kind, run, index, edge_time_ns, time.monotonic_ns())


def _bind(sock: zmq.Socket, endpoint: str, what: str) -> str:
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        raise TtlWireError(f"{what}: cannot bind {endpoint!r}: {exc}") from None
    return sock.getsockopt_string(zmq.LAST_ENDPOINT)


class TtlWirePublisher:
    """The cable's source end; see the module docstring. ``endpoint`` after init is the
    bound address (a ``tcp://...:0`` request is resolved to the port picked)."""

    def __init__(self, endpoint: str, *, beacon_interval_s: float = DEFAULT_BEACON_S, name: str = "ttl-wire") -> None:
        if not beacon_interval_s > 0:
            raise ValueError(f"{name}: beacon_interval_s must be > 0, got {beacon_interval_s!r}")
        self.name = name
        self._lock = threading.Lock()
        self._context = realtime.wire_context()
        self._socket = self._context.socket(zmq.XPUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SNDHWM, HWM)
        self._socket.setsockopt(zmq.XPUB_VERBOSER, 1)  # see every (un)subscription: count them
        try:
            self.endpoint = _bind(self._socket, endpoint, name)
        except TtlWireError:
            self._socket.close(0)
            self._context.term()
            raise
        self._subscribers = 0
        self._run = 0
        self._next_index: int | None = None  # None before the first pulse of a run
        self._last_edge_ns = 0
        self._published = 0
        self._beacon_interval_s = beacon_interval_s
        self._closing = threading.Event()
        self._beacon_thread = threading.Thread(target=self._beacons, name=f"{name}-beacon", daemon=True)
        self._beacon_thread.start()

    # -- sources ---------------------------------------------------------------------------

    def attach(self, source: EventSource[Pulse]) -> Subscription:
        """Publish every pulse of ``source`` (the sim bus, an emulator, a pulse train: anything
        with ``subscribe(listener) -> Subscription``); ``close()`` the result to detach."""
        if not callable(getattr(source, "subscribe", None)):
            raise TypeError(f"{self.name}: {source!r} is not a pulse source (it has no subscribe)")
        return source.subscribe(self.publish)

    def publish(self, pulse: Pulse) -> None:
        """Send one pulse. An index that does not follow the last one's starts a new run
        when it goes back (the source was re-armed); a forward jump is sent as it is."""
        with self._lock:
            if self._closing.is_set():
                raise TtlWireError(f"{self.name}: closed")
            if self._next_index is None or pulse.index < self._next_index:
                self._run += 1
            self._next_index = pulse.index + 1
            self._last_edge_ns = pulse.edge_time_ns
            self._published += 1
            # (subscriptions are counted by the beacon thread and `subscribers`, not here: a
            # recv that raises zmq.Again per pulse cost ~7 µs, 8x the pack and send)
            self._socket.send(_pack(KIND_PULSE, self._run, pulse.index, pulse.edge_time_ns))

    # -- the handshake ---------------------------------------------------------------------

    @property
    def subscribers(self) -> int:
        with self._lock:
            self._drain_subscriptions()
            return self._subscribers

    def wait_for_subscribers(self, count: int, timeout_s: float) -> bool:
        """Block until ``count`` receivers are connected and subscribed; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while self.subscribers < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._closing.wait(min(0.002, remaining))
        return True

    def _drain_subscriptions(self) -> None:
        """Count (un)subscriptions the XPUB received. Caller holds the lock."""
        while True:
            try:
                event = self._socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            if event[:1] == b"\x01":
                self._subscribers += 1
            elif event[:1] == b"\x00":
                self._subscribers = max(0, self._subscribers - 1)

    @property
    def pulses_published(self) -> int:
        with self._lock:
            return self._published

    # -- beacons and lifetime ----------------------------------------------------------------

    def _beacons(self) -> None:
        # real-time like the pulse thread it shares the socket's lock with: an ordinary
        # thread preempted inside that lock would hold the next pulse up (priority inversion)
        granted = realtime.make_current_thread_realtime(f"{self.name} beacon thread")
        try:
            while not self._closing.wait(self._beacon_interval_s):
                with self._lock:
                    if self._closing.is_set():
                        return
                    self._drain_subscriptions()
                    count = 0 if self._next_index is None else self._next_index
                    self._socket.send(_pack(KIND_BEACON, self._run, count, self._last_edge_ns))
        finally:
            realtime.thread_done(granted)

    def close(self) -> None:
        """Stop beaconing and close the socket; receivers see the wire go quiet."""
        with self._lock:
            if self._closing.is_set():
                return
            self._closing.set()
        self._beacon_thread.join()
        with self._lock:
            self._socket.close(0)
        self._context.term()

    def __enter__(self) -> TtlWirePublisher:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class TtlWireReceiver:
    """The cable's camera end, in another process; see the module docstring.

    ``clock`` must be the publisher's clock domain (``time.monotonic_ns`` on one machine).
    """

    def __init__(
        self,
        endpoint: str,
        *,
        name: str = "ttl-wire receiver",
        alive_timeout_s: float = 5 * DEFAULT_BEACON_S,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.name = name
        self.endpoint = endpoint
        self._clock = clock
        self._alive_timeout_ns = int(alive_timeout_s * 1e9)
        self._pulses: Listeners[Pulse] = Listeners(f"{name} pulses")
        self._missed_listeners: Listeners[MissedPulses] = Listeners(f"{name} missed pulses")
        self._lock = threading.Lock()
        # wait_for_pulses: notified only once a waiter's count is reached, never per pulse:
        # a waiter woken per pulse takes the GIL each time, and an ordinary thread preempted
        # while it holds the GIL delays the (real-time) receiver thread's next stamp
        self._delivered = threading.Condition(self._lock)
        self._waiting_for: list[int] = []  # the counts wait_for_pulses callers wait for
        self._connected = threading.Event()
        self._closing = threading.Event()
        self._received = self._missed = self._runs = self._stale = self._malformed = 0
        self._run: int | None = None
        self._expected = 0  # the next index due in the current run
        self._last_index: int | None = None
        self._last_heard_ns: int | None = None
        self._lateness = np.zeros(LATENESS_WINDOW, dtype=np.int64)
        self._transport = np.zeros(LATENESS_WINDOW, dtype=np.int64)
        self._lateness_max_ns: int | None = None
        self._context = realtime.wire_context()
        self._socket = self._context.socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.RCVHWM, HWM)
        self._socket.setsockopt(zmq.RCVTIMEO, _RECEIVE_TIMEOUT_MS)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            self._socket.connect(endpoint)
        except zmq.ZMQError as exc:
            self._socket.close(0)
            self._context.term()
            raise TtlWireError(f"{name}: cannot connect to {endpoint!r}: {exc}") from None
        self._thread = threading.Thread(target=self._receive_loop, name=name, daemon=True)
        self._thread.start()

    def subscribe(self, listener: PulseListener) -> Subscription:
        """``listener(Pulse)`` for every pulse that arrives, in index order."""
        return self._pulses.subscribe(listener)

    def subscribe_missed(self, listener: Callable[[MissedPulses], None]) -> Subscription:
        """``listener(MissedPulses)`` for every gap, when it becomes known."""
        return self._missed_listeners.subscribe(listener)

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until the first message (a beacon or a pulse) has arrived."""
        return self._connected.wait(timeout_s)

    def stats(self) -> TtlWireStats:
        with self._lock:
            n = min(self._received, LATENESS_WINDOW)
            lateness = self._lateness[:n] if n else None
            transport = self._transport[:n] if n else None
            heard = self._last_heard_ns
            alive = heard is not None and self._clock() - heard <= self._alive_timeout_ns
            return TtlWireStats(
                received=self._received,
                missed=self._missed,
                runs=self._runs,
                run=self._run,
                last_index=self._last_index,
                stale=self._stale,
                malformed=self._malformed,
                publisher_alive=alive,
                lateness_p50_ns=_percentile(lateness, 50),
                lateness_p99_ns=_percentile(lateness, 99),
                lateness_max_ns=self._lateness_max_ns,
                transport_p50_ns=_percentile(transport, 50),
                transport_p99_ns=_percentile(transport, 99),
            )

    def recent_timings(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lateness_ns, transport_ns)`` of the newest deliveries (up to ``LATENESS_WINDOW``),
        oldest first: the samples behind ``stats()``'s percentiles (benchmarks pool them)."""
        with self._lock:
            n = min(self._received, LATENESS_WINDOW)
            start = self._received % LATENESS_WINDOW if self._received > LATENESS_WINDOW else 0
            order = (np.arange(n) + start) % LATENESS_WINDOW
            return self._lateness[order], self._transport[order]  # fancy indexing copies

    def wait_for_pulses(self, count: int, timeout_s: float) -> bool:
        """Block until ``count`` pulses were delivered (received, not missed); False on timeout."""
        with self._delivered:
            self._waiting_for.append(count)
            try:
                return self._delivered.wait_for(lambda: self._received >= count, timeout_s)
            finally:
                self._waiting_for.remove(count)

    def _receive_loop(self) -> None:
        granted = realtime.make_current_thread_realtime(f"{self.name} thread")
        recv, clock, closing = self._socket.recv, self._clock, self._closing
        try:
            while not closing.is_set():
                # one blocking recv per message (RCVTIMEO bounds it, so close() is seen):
                # no poll, no recv that raises zmq.Again after each message
                try:
                    data = recv()
                except zmq.Again:
                    continue
                self._on_message(data, clock())
        except zmq.ZMQError as exc:
            if not self._closing.is_set():
                logger.error("%s: the wire failed: %s", self.name, exc)
        finally:
            self._socket.close(0)
            realtime.thread_done(granted)

    def _on_message(self, data: bytes, now_ns: int) -> None:
        if len(data) != _WIRE.size:
            self._count_malformed(f"{len(data)} bytes, expected {_WIRE.size}")
            return
        magic, version, kind, run, index, edge_ns, sent_ns = _WIRE.unpack(data)
        if magic != _MAGIC or version != WIRE_VERSION or kind not in (KIND_PULSE, KIND_BEACON) or index < 0:
            self._count_malformed(f"magic {magic!r}, version {version}, kind {kind}, index {index}")
            return
        pulse: Pulse | None = None
        missed: MissedPulses | None = None
        with self._lock:
            self._last_heard_ns = now_ns
            first = self._run is None
            if run != self._run:
                self._run = run
                self._runs += run > 0  # run 0: the publisher's beacons before its first pulse
                self._last_index = None
                # The first message seen is where this receiver joined the wire: pulses
                # before it were never its to miss. A later run starts at index 0.
                self._expected = index if first else 0
            if index > self._expected:
                missed = MissedPulses(run, self._expected, index - 1)
                self._missed += missed.count
                self._expected = index
            if kind == KIND_PULSE:
                if index < self._expected:
                    self._stale += 1
                else:
                    self._expected = index + 1
                    self._last_index = index
                    pulse = Pulse(index, edge_ns, now_ns)
                    slot = self._received % LATENESS_WINDOW
                    self._lateness[slot] = now_ns - edge_ns
                    self._transport[slot] = now_ns - sent_ns
                    if self._lateness_max_ns is None or now_ns - edge_ns > self._lateness_max_ns:
                        self._lateness_max_ns = now_ns - edge_ns
                    self._received += 1
                    if self._waiting_for and self._received >= min(self._waiting_for):
                        self._delivered.notify_all()
        self._connected.set()
        if missed is not None:
            logger.debug("%s: missed pulses %d..%d of run %d", self.name, missed.first_index, missed.last_index, run)
            self._missed_listeners.emit(missed)
        if pulse is not None:
            self._pulses.emit(pulse)

    def _count_malformed(self, what: str) -> None:
        with self._lock:
            self._malformed += 1
            count = self._malformed
        if count <= 3 or count % 1000 == 0:
            logger.warning("%s: not a TTL-wire message (%s); %d so far", self.name, what, count)

    def close(self) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        self._thread.join()
        self._context.term()

    def __enter__(self) -> TtlWireReceiver:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _percentile(values: np.ndarray | None, q: float) -> int | None:
    return None if values is None else int(np.percentile(values, q))


# -- a receiver in a process of its own ----------------------------------------------------------


def listen(endpoint: str, pulses: int, timeout_s: float) -> TtlWireStats:
    """Receive until ``pulses`` pulses arrived (or ``timeout_s``); print ``connected`` once
    the wire is heard, so a parent can start the source then (a handshake, not a sleep)."""
    with TtlWireReceiver(endpoint) as receiver:
        if not receiver.wait_connected(timeout_s):
            raise TtlWireError(f"no TTL-wire message from {endpoint!r} within {timeout_s:g} s")
        print("connected", flush=True)
        receiver.wait_for_pulses(pulses, timeout_s)
        return receiver.stats()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trigger.ttl_wire", description="receive the simulated TTL wire")
    actions = parser.add_subparsers(dest="action", required=True)
    listen_parser = actions.add_parser("listen", help="receive N pulses, print statistics as JSON")
    listen_parser.add_argument("endpoint")
    listen_parser.add_argument("--pulses", type=int, required=True)
    listen_parser.add_argument("--timeout", type=float, default=30.0)
    args = parser.parse_args(argv)
    try:
        stats = listen(args.endpoint, args.pulses, args.timeout)
    except TtlWireError as exc:
        print(f"ttl wire: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(asdict(stats)), flush=True)
    return 0 if stats.received >= args.pulses else 1


if __name__ == "__main__":
    sys.exit(main())
