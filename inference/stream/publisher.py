"""The pose-stream publisher: an XPUB socket that sends ``meta`` to every new subscriber.

One thread owns the XPUB socket (ZeroMQ sockets are not thread-safe). ``publish`` may be
called from any thread: it encodes the pose there and hands the bytes to the publisher
thread over an ``inproc`` pipe, never blocking. The thread sends poses, answers every
subscription to ``meta`` with a meta message (``XPUB_VERBOSER`` shows each one), and
repeats meta every ``meta_interval_s``.

What is counted, and what ZeroMQ cannot tell (docs/pose-stream.md, "Slow subscribers"):
an XPUB keeps one queue per subscriber, ``sndhwm`` messages deep; when a subscriber's
queue is full libzmq drops that subscriber's copy silently and sends to the others. No
API reports those drops per subscriber (only the draft ``ZMQ_EVENT_PIPES_STATS``), so
each pose carries ``seq`` and every subscriber counts its own losses from the gaps.
The publisher counts what it can see: poses dropped because its own thread fell behind
(``dropped_backlog``), sends refused by the socket (``dropped_socket``: non-blocking
send, ``zmq.Again``; a lossy XPUB never refuses, so this stays 0 unless libzmq changes),
and the subscriptions it holds.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import zmq

from inference.stream.messages import (
    DEFAULT_CLOCK,
    META_TOPIC,
    POSE_TOPIC,
    AnimalPose,
    StreamMeta,
    encode_meta,
    encode_pose,
)

log = logging.getLogger(__name__)

DEFAULT_SNDHWM = 1000  # ~33 s of poses at 30 Hz queued per subscriber before it loses any
_BACKLOG_HWM = 10_000  # poses waiting for the publisher thread
_instance_ids = itertools.count()


@dataclass(frozen=True)
class PublisherStatus:
    """A snapshot of the publisher: what it sent and what it had to drop."""

    endpoint: str
    session: str
    published: int  # pose messages handed to the XPUB socket
    dropped_backlog: int  # poses dropped before the socket: the publisher thread fell behind
    dropped_socket: int  # sends the XPUB refused (zmq.Again)
    meta_sent: int
    subscriptions: int  # live subscriptions to 'pose' (a subscriber to everything counts too)
    subscribers_seen: int  # subscriptions to 'pose' ever received
    running: bool
    last_error: str | None


class PosePublisher:
    """Publish one ``pose`` message per trigger index on ``endpoint`` (bound here).

    ``endpoint`` is a ZeroMQ address to bind (``tcp://*:5552``, ``tcp://127.0.0.1:0``
    for a free port, ``ipc://PATH``); :attr:`endpoint` is the address bound. Use as a
    context manager or call :meth:`close`.
    """

    def __init__(
        self,
        endpoint: str,
        *,
        session: str = "",
        meta: StreamMeta | None = None,
        sndhwm: int = DEFAULT_SNDHWM,
        trigger_clock: str = DEFAULT_CLOCK,
        context: zmq.Context | None = None,
    ) -> None:
        if not isinstance(sndhwm, int) or sndhwm < 1:
            raise ValueError(f"sndhwm {sndhwm!r}: expected a positive integer (messages)")
        self._meta = meta or StreamMeta()
        if not self._meta.meta_interval_s > 0:
            raise ValueError(f"meta_interval_s {self._meta.meta_interval_s!r}: expected a positive number of seconds")
        self._session = session
        self._trigger_clock = trigger_clock
        self._context = context or zmq.Context.instance()
        self._pipe_address = f"inproc://oms-pose-publisher-{id(self)}-{next(_instance_ids)}"
        self._xpub = self._context.socket(zmq.XPUB)
        self._xpub.setsockopt(zmq.LINGER, 200)  # close() still flushes the last poses briefly
        self._xpub.setsockopt(zmq.SNDHWM, sndhwm)
        self._xpub.setsockopt(zmq.XPUB_VERBOSER, 1)  # every (un)subscribe, not only the first
        try:
            self._xpub.bind(endpoint)
        except zmq.ZMQError as exc:
            self._xpub.close()
            raise ValueError(f"pose stream endpoint {endpoint!r}: cannot bind ({exc})") from None
        self.endpoint = self._xpub.getsockopt_string(zmq.LAST_ENDPOINT)
        self._pull = self._context.socket(zmq.PULL)
        self._pull.setsockopt(zmq.LINGER, 0)
        self._pull.bind(self._pipe_address)
        self._push = self._context.socket(zmq.PUSH)
        self._push.setsockopt(zmq.LINGER, 0)
        self._push.setsockopt(zmq.SNDHWM, _BACKLOG_HWM)
        self._push.connect(self._pipe_address)
        self._push_lock = threading.Lock()  # publish() may be called from several threads
        self._seq = 0
        self._published = 0
        self._dropped_backlog = 0
        self._dropped_socket = 0
        self._meta_sent = 0
        self._subscriptions = 0
        self._subscribers_seen = 0
        self._last_error: str | None = None
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pose-publisher", daemon=True)
        self._thread.start()

    # --- the caller's side --------------------------------------------------------

    def publish(
        self,
        trigger_index: int,
        trigger_time_ns: int,
        animals: Sequence[AnimalPose],
        *,
        session: str | None = None,
    ) -> bool:
        """Queue the pose of one trigger index; False (and counted) if it had to be dropped.

        Never blocks. ``trigger_time_ns`` is on the publisher's ``trigger_clock``; the
        publish time is taken here, on ``CLOCK_REALTIME`` (``time.time_ns()``).
        """
        if self._closed:
            raise RuntimeError("publish() on a closed PosePublisher")
        if isinstance(trigger_index, bool) or not isinstance(trigger_index, int) or trigger_index < 0:
            raise ValueError(f"trigger_index {trigger_index!r}: expected a non-negative integer")
        if isinstance(trigger_time_ns, bool) or not isinstance(trigger_time_ns, int) or trigger_time_ns < 0:
            raise ValueError(f"trigger_time_ns {trigger_time_ns!r}: expected a non-negative integer (ns)")
        if not all(isinstance(a, AnimalPose) for a in animals):
            raise TypeError("animals: expected a sequence of AnimalPose")
        ids = [a.id for a in animals]
        if len(set(ids)) != len(ids):
            raise ValueError(f"animal ids {ids}: each animal must appear once")
        n = len(self._meta.landmarks)
        for a in animals:
            if a.n_landmarks != n:
                raise ValueError(f"animal {a.id}: {a.n_landmarks} landmarks, the stream's meta names {n}")
        with self._push_lock:
            seq = self._seq
            self._seq += 1
            body = encode_pose(
                self._session if session is None else session,
                trigger_index,
                trigger_time_ns,
                time.time_ns(),
                seq,
                animals,
                trigger_clock=self._trigger_clock,
                publish_clock=DEFAULT_CLOCK,
            )
            try:
                self._push.send(body, zmq.NOBLOCK)
            except zmq.Again:
                self._dropped_backlog += 1
                return False
        return True

    def set_session(self, session: str) -> None:
        """The session name later poses carry (``seq`` runs on across sessions)."""
        self._session = session

    @property
    def session(self) -> str:
        return self._session

    def status(self) -> PublisherStatus:
        return PublisherStatus(
            endpoint=self.endpoint,
            session=self._session,
            published=self._published,
            dropped_backlog=self._dropped_backlog,
            dropped_socket=self._dropped_socket,
            meta_sent=self._meta_sent,
            subscriptions=self._subscriptions,
            subscribers_seen=self._subscribers_seen,
            running=self._thread.is_alive(),
            last_error=self._last_error,
        )

    def close(self) -> None:
        """Stop the publisher thread and close the sockets (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=5)
        with self._push_lock:
            self._push.close()
        if not self._thread.is_alive():  # else the thread still owns them; it closes on exit
            self._pull.close()
            self._xpub.close()

    def __enter__(self) -> PosePublisher:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- the publisher thread -----------------------------------------------------

    def _run(self) -> None:
        poller = zmq.Poller()
        poller.register(self._xpub, zmq.POLLIN)
        poller.register(self._pull, zmq.POLLIN)
        interval_ns = int(self._meta.meta_interval_s * 1e9)
        next_meta = time.monotonic_ns() + interval_ns
        try:
            while not self._stop.is_set():
                timeout_ms = max(0, min(100, (next_meta - time.monotonic_ns()) // 1_000_000))
                events = dict(poller.poll(timeout_ms))
                if self._pull in events:
                    self._drain_poses()
                if self._xpub in events:
                    self._handle_subscriptions()
                if time.monotonic_ns() >= next_meta:
                    self._send_meta()
                    next_meta = time.monotonic_ns() + interval_ns
            self._drain_poses()  # what publish() queued before close() still goes out
        except Exception as exc:  # a bug here must show in status(), not vanish with the thread
            self._last_error = f"{type(exc).__name__}: {exc}"
            log.exception("pose publisher thread stopped")
        finally:
            if self._closed:
                self._pull.close()
                self._xpub.close()

    def _drain_poses(self) -> None:
        for _ in range(_BACKLOG_HWM):  # bounded, so subscriptions and meta keep their turn
            try:
                body = self._pull.recv(zmq.NOBLOCK, copy=True)
            except zmq.Again:
                return
            try:
                self._xpub.send_multipart((POSE_TOPIC, body), zmq.NOBLOCK)
                self._published += 1
            except zmq.Again:
                self._dropped_socket += 1

    def _handle_subscriptions(self) -> None:
        send_meta = False
        while True:
            try:
                message = self._xpub.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            if not message or message[0] not in (0, 1):
                continue  # not a subscription message
            subscribing, prefix = message[0] == 1, message[1:]
            if POSE_TOPIC.startswith(prefix):
                if subscribing:
                    self._subscriptions += 1
                    self._subscribers_seen += 1
                else:
                    self._subscriptions = max(0, self._subscriptions - 1)
            if subscribing and META_TOPIC.startswith(prefix):
                send_meta = True
        if send_meta:
            self._send_meta()

    def _send_meta(self) -> None:
        body = encode_meta(self._meta, session=self._session, publish_time_ns=time.time_ns())
        try:
            self._xpub.send_multipart((META_TOPIC, body), zmq.NOBLOCK)
            self._meta_sent += 1
        except zmq.Again:
            self._dropped_socket += 1
