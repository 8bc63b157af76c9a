"""The pose-stream publisher: an XPUB socket that sends ``meta`` to every new subscriber.

``publish`` sends from the caller's thread, straight onto the XPUB socket (no hand-off to
another thread, so no wait for the GIL between the pose and the wire). A small watcher
thread answers subscriptions: it sleeps in ``select`` on the socket's file descriptor
(which touches no socket state), then, holding the same lock as ``publish`` (ZeroMQ
sockets are not thread-safe; the lock is the memory barrier that makes sharing legal),
reads every subscription message (``XPUB_VERBOSER`` shows each one) and answers a
subscription to ``meta`` with a meta message. It repeats meta every ``meta_interval_s``.
``publish`` also checks for pending subscriptions after each send, since a send can
consume the descriptor's edge-triggered wake-up.

What is counted, and what ZeroMQ cannot tell (docs/pose-stream.md, "Slow subscribers"):
an XPUB keeps one queue per subscriber, ``sndhwm`` messages deep; when a subscriber's
queue is full libzmq drops that subscriber's copy silently and sends to the others. No
API reports those drops per subscriber (only the draft ``ZMQ_EVENT_PIPES_STATS``), so
each pose carries ``seq`` and every subscriber counts its own losses from the gaps.
The publisher counts what it can see: sends the socket refused (``dropped``:
non-blocking send, ``zmq.Again``; a lossy XPUB never refuses, so this stays 0 unless
libzmq changes) and the subscriptions it holds.
"""

from __future__ import annotations

import logging
import select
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
_WATCH_S = 0.02  # the watcher's longest sleep between looks at the socket


@dataclass(frozen=True)
class PublisherStatus:
    """A snapshot of the publisher: what it sent and what it had to drop."""

    endpoint: str
    session: str
    published: int  # pose messages handed to the XPUB socket
    dropped: int  # sends the XPUB refused (zmq.Again): poses no subscriber got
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
        self._fd = self._xpub.getsockopt(zmq.FD)
        self._lock = threading.Lock()  # every use of the socket, from any thread
        self._seq = 0
        self._published = 0
        self._dropped = 0
        self._meta_sent = 0
        self._subscriptions = 0
        self._subscribers_seen = 0
        self._last_error: str | None = None
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="pose-publisher-meta", daemon=True)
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

        Never blocks (beyond the lock, held for one send). ``trigger_time_ns`` is on the publisher's ``trigger_clock``; the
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
        with self._lock:
            if self._closed:
                raise RuntimeError("publish() on a closed PosePublisher")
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
                self._xpub.send_multipart((POSE_TOPIC, body), zmq.NOBLOCK)
                self._published += 1
                sent = True
            except zmq.Again:
                self._dropped += 1
                sent = False
            if self._xpub.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                self._handle_subscriptions()
        return sent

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
            dropped=self._dropped,
            meta_sent=self._meta_sent,
            subscriptions=self._subscriptions,
            subscribers_seen=self._subscribers_seen,
            running=self._thread.is_alive(),
            last_error=self._last_error,
        )

    def close(self) -> None:
        """Stop the watcher thread and close the socket (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._thread.join(timeout=5)
        with self._lock:
            self._xpub.close()

    def __enter__(self) -> PosePublisher:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- the publisher thread -----------------------------------------------------

    def _watch(self) -> None:
        interval_ns = int(self._meta.meta_interval_s * 1e9)
        next_meta = time.monotonic_ns() + interval_ns
        try:
            while not self._stop.is_set():
                # Bounded wait: ZMQ_FD is edge-triggered, so a wake-up consumed elsewhere
                # delays a subscription's meta by at most _WATCH_S.
                wait_s = max(0.0, min(_WATCH_S, (next_meta - time.monotonic_ns()) / 1e9))
                select.select([self._fd], [], [], wait_s)
                with self._lock:
                    if self._closed:
                        return
                    if self._xpub.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                        self._handle_subscriptions()
                    if time.monotonic_ns() >= next_meta:
                        self._send_meta()
                        next_meta = time.monotonic_ns() + interval_ns
        except Exception as exc:  # a bug here must show in status(), not vanish with the thread
            self._last_error = f"{type(exc).__name__}: {exc}"
            log.exception("pose publisher watcher stopped")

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
            self._dropped += 1
