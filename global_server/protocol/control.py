"""Request/reply over ZeroMQ for the control plane: ``ControlServer`` (ROUTER, binds) and
``ControlClient`` (DEALER, connects), with heartbeats and optional CURVE.

Either side may send a request and wait for its reply (``request``), send a message that
wants none (``send``), and answer the other side's requests with handlers registered per
message type. A handler is ``handler(message, peer) -> Message | None``; it runs on one
handler thread per endpoint, in arrival order, so commands from one peer are handled in
the order sent. It answers an error by raising :class:`CommandFailed` (or
:class:`ProtocolError`); any other exception becomes an ``internal`` error reply and is
logged: a receiver never dies of a message.

Everything the socket receives is decoded with the protocol's limits before anything else
sees it. A malformed, oversize, unknown or mistyped message is answered with an ``error``
(``reply_to`` set where its ``id`` could be read) and counted. Heartbeats are answered on
the I/O thread, so a slow handler never makes a peer look dead.

One socket, one I/O thread: ZeroMQ sockets are not thread-safe, so other threads hand
outgoing messages to the I/O thread through an outbox and an inproc wake-up pair (one
wake-up in flight at most, however many messages wait). Nothing queued is dropped: what
the socket will not take now (a DEALER at its high-water mark, or not yet connected) stays
at the head of the outbox until the socket is writable; a sender finding ``OUTBOX_LIMIT``
messages waiting blocks until there is room, and after ``send_timeout_s`` raises
:class:`ControlTimeout` rather than grow without bound. A received request goes to an
idle handler thread at once; while it is busy, the rest of the socket drain follows in one
batch (one hand-off per drain, not per message), and a handler queue near ``HANDLER_QUEUE``
makes the I/O thread wait briefly (back-pressure) before it answers "busy".
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import zmq
from zmq.utils.monitor import recv_monitor_message

from global_server.protocol.codec import (
    MAX_MESSAGE_BYTES,
    Envelope,
    ProtocolError,
    decode_envelope,
    encode,
)
from global_server.protocol.curve import CurveClientKeys, CurveServerKeys, start_authenticator
from global_server.protocol.messages import Error, ErrorCode, Heartbeat, Message

# Peer events use the appliance's one observer style; trigger.observe is stdlib-only, and
# this is the one edge between the layer-1 packages that import-linter allows.
from trigger.observe import Listeners, Subscription

logger = logging.getLogger(__name__)

DEFAULT_HEARTBEAT_S = 0.5  # a lost peer is noticed within 3 intervals (1.5 s; the operator wants < 2 s)
DEFAULT_TIMEOUT_S = 5.0
HANDLER_QUEUE = 1024  # requests waiting for the handler thread; beyond it: "busy" errors
OUTBOX_LIMIT = 10_000  # messages waiting to go out; beyond it a sender blocks (send_timeout_s)
DEFAULT_SEND_TIMEOUT_S = 30.0
CLOSE_FLUSH_S = 1.0  # close() waits at most this for queued messages to go out
HANDLER_STALL_S = 0.05  # the I/O thread waits at most this for a full handler queue (heartbeats: 0.5 s)
RECV_BATCH = 256  # messages taken from the socket per drain: the outbox and ticks are served too
HARD_LIMIT_FACTOR = 4  # ZMQ_MAXMSGSIZE: a peer sending 4x the limit is disconnected, not parsed


@dataclass(frozen=True)
class Peer:
    """Who sent a message: the ROUTER routing id (``b""`` for the server, seen from a
    client) and the CURVE public key it authenticated with (Z85, None without CURVE)."""

    identity: bytes
    public_key: str | None = None


@dataclass(frozen=True)
class PeerInfo:
    peer: Peer
    last_heard_ns: int  # time.monotonic_ns
    alive: bool  # heard from within the peer timeout


@dataclass(frozen=True)
class PeerEvent:
    peer: Peer
    kind: str  # "joined" or "lost"


@dataclass(frozen=True)
class ControlStats:
    """A snapshot: what this endpoint received, sent and refused."""

    received: int
    sent: int
    errors_sent: dict[str, int]  # ErrorCode value -> count
    handler_failures: int
    unmatched_replies: int  # replies to requests that had already timed out


class CommandFailed(Exception):
    """Raised by a handler: answer the request with an error of this code."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code


class RemoteError(Exception):
    """The other side answered a request with an ``error``."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.remote_message = message


class ControlTimeout(TimeoutError):
    """No reply in time (the peer is gone, busy, or refused our CURVE handshake)."""


Handler = Callable[[Message, Peer], Message | None]
Listener = Callable[[PeerEvent], None]


class _Pending:
    __slots__ = ("done", "reply")

    def __init__(self) -> None:
        self.done = threading.Event()
        self.reply: Envelope | None = None


class _ControlEndpoint:
    """What server and client share: the I/O loop, the handler thread, correlation."""

    _socket_type: int

    def __init__(
        self,
        handlers: Mapping[type[Message], Handler] | None,
        *,
        heartbeat_interval_s: float,
        peer_timeout_s: float | None,
        max_message_bytes: int,
        name: str,
    ) -> None:
        if not heartbeat_interval_s > 0:
            raise ValueError(f"{name}: heartbeat_interval_s must be > 0, got {heartbeat_interval_s!r}")
        handlers = dict(handlers or {})
        for cls, handler in handlers.items():
            if not (isinstance(cls, type) and issubclass(cls, Message)) or cls is Heartbeat:
                raise TypeError(f"{name}: handlers are keyed by message class (not Heartbeat), got {cls!r}")
            if not callable(handler):
                raise TypeError(f"{name}: the handler for {cls.TYPE!r} must be callable, got {handler!r}")
        self.name = name
        self._handlers = {cls.TYPE: handler for cls, handler in handlers.items()}
        self.heartbeat_interval_s = heartbeat_interval_s
        self.peer_timeout_s = 3 * heartbeat_interval_s if peer_timeout_s is None else peer_timeout_s
        self._max_bytes = max_message_bytes
        self._ids = itertools.count(1)
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self.send_timeout_s = DEFAULT_SEND_TIMEOUT_S
        # The outbox: senders append, the I/O thread sends and pops from the left. _room
        # guards it and wakes senders blocked at OUTBOX_LIMIT; _wake_pending says a wake-up
        # is already on its way, so the PAIR never fills (it used to raise zmq.Again).
        self._outbox: deque[tuple[bytes | None, bytes]] = deque()
        self._room = threading.Condition(threading.Lock())
        self._wake_pending = False
        self._senders_waiting = 0  # blocked in _wait_for_room (guarded by _room)
        self._out_blocked = False  # the socket refused a send: wait for POLLOUT (I/O thread only)
        # Received requests, in batches, for the handler thread; None closes it.
        self._work: queue.SimpleQueue[list[tuple[Envelope, Peer]] | None] = queue.SimpleQueue()
        self._waiting_lock = threading.Lock()
        self._waiting = 0  # requests handed over and not yet handled
        self._handled = threading.Event()  # set by the handler after a batch (back-pressure)
        self._io_waiting = False  # the I/O thread waits on _handled
        self._batch: list[tuple[Envelope, Peer]] = []  # this drain's requests (I/O thread only)
        self._stats_lock = threading.Lock()
        self._received = self._sent = self._handler_failures = self._unmatched = 0
        self._errors_sent: Counter[str] = Counter()
        self._closing = threading.Event()  # no new sends (but the reply to the request being handled)
        self._stop_io = threading.Event()  # the I/O thread stops: after the outbox is flushed
        self._context = zmq.Context()
        self._authenticator = None
        self._wake_lock = threading.Lock()
        self._wake_address = f"inproc://{name}-wake-{id(self)}"
        self._wake_rx = self._context.socket(zmq.PAIR)
        self._wake_rx.bind(self._wake_address)
        self._wake_tx = self._context.socket(zmq.PAIR)
        self._wake_tx.connect(self._wake_address)
        self._socket = self._context.socket(self._socket_type)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.MAXMSGSIZE, HARD_LIMIT_FACTOR * max_message_bytes)
        self._io_thread: threading.Thread | None = None
        self._handler_thread: threading.Thread | None = None
        self._monitor: zmq.Socket | None = None  # connection events, where a subclass watches them

    def _start_threads(self) -> None:
        self._io_thread = threading.Thread(target=self._io_loop, name=f"{self.name}-io", daemon=True)
        self._handler_thread = threading.Thread(
            target=self._handler_loop, name=f"{self.name}-handler", daemon=True
        )
        self._io_thread.start()
        self._handler_thread.start()

    def _close_sockets(self) -> None:
        for sock in (self._wake_rx, self._wake_tx):
            sock.close(0)
        if self._authenticator is not None:
            self._authenticator.stop()
        self._context.term()

    # -- sending ------------------------------------------------------------------------

    def _queue(self, identity: bytes | None, data: bytes) -> None:
        if self._closing.is_set() and (
            self._stop_io.is_set() or threading.current_thread() is not self._handler_thread
        ):
            raise RuntimeError(f"{self.name}: closed")
        with self._room:
            if len(self._outbox) >= OUTBOX_LIMIT:
                self._wait_for_room()
            self._outbox.append((identity, data))
            wake = not self._wake_pending
            self._wake_pending = True
        if wake:
            self._wake()

    def _wait_for_room(self) -> None:
        """With ``_room`` held: block until the outbox is under its limit (or give up)."""
        deadline = time.monotonic() + self.send_timeout_s
        while len(self._outbox) >= OUTBOX_LIMIT:
            if self._closing.is_set():
                raise RuntimeError(f"{self.name}: closed")
            left = deadline - time.monotonic()
            if left <= 0 or threading.current_thread() is self._io_thread:
                raise ControlTimeout(
                    f"{self.name}: {len(self._outbox)} messages still waiting to go out after "
                    f"{self.send_timeout_s:g} s: the peer is not taking them"
                )
            self._senders_waiting += 1
            try:
                self._room.wait(min(left, 0.1))
            finally:
                self._senders_waiting -= 1

    def _wake(self) -> None:
        with self._wake_lock:
            try:
                self._wake_tx.send(b"", zmq.NOBLOCK)
            except zmq.Again:  # cannot happen with one wake-up in flight; the tick would serve it
                logger.debug("%s: wake-up pipe full", self.name)

    def _request(self, identity: bytes | None, message: Message, timeout_s: float) -> Message:
        request_id = next(self._ids)
        data = encode(message, id=request_id)
        pending = _Pending()
        with self._pending_lock:
            self._pending[request_id] = pending
        try:
            self._queue(identity, data)
            if not pending.done.wait(timeout_s):
                raise ControlTimeout(
                    f"{self.name}: no reply to {message.TYPE!r} within {timeout_s:g} s"
                )
        finally:
            with self._pending_lock:
                self._pending.pop(request_id, None)
        assert pending.reply is not None
        reply = pending.reply.message
        if isinstance(reply, Error):
            raise RemoteError(reply.code, reply.message)
        return reply

    # -- statistics ---------------------------------------------------------------------

    def stats(self) -> ControlStats:
        with self._stats_lock:
            return ControlStats(
                self._received, self._sent, dict(self._errors_sent), self._handler_failures, self._unmatched
            )

    # -- the I/O thread -----------------------------------------------------------------

    def _io_loop(self) -> None:
        poller = zmq.Poller()
        poller.register(self._socket, zmq.POLLIN)
        poller.register(self._wake_rx, zmq.POLLIN)
        if self._monitor is not None:
            poller.register(self._monitor, zmq.POLLIN)
        polling_out = False
        tick_ms = max(1, int(self.heartbeat_interval_s * 1000 / 2))
        recv = self._socket.recv_multipart
        try:
            self._tick(time.monotonic_ns())  # a client's first heartbeat goes out at once
            while not self._stop_io.is_set():
                if self._out_blocked != polling_out:
                    polling_out = self._out_blocked
                    poller.modify(self._socket, zmq.POLLIN | (zmq.POLLOUT if polling_out else 0))
                events = dict(poller.poll(tick_ms))
                if self._wake_rx in events:
                    while self._wake_rx.poll(0):
                        self._wake_rx.recv()
                if self._monitor is not None and self._monitor in events:
                    while self._monitor.poll(0):
                        self._on_monitor_event(recv_monitor_message(self._monitor))
                socket_events = events.get(self._socket, 0)
                if socket_events & zmq.POLLOUT:
                    self._out_blocked = False
                self._flush_outbox()
                if socket_events & zmq.POLLIN:
                    self._wait_for_handler()
                    for _ in range(RECV_BATCH):
                        try:
                            frames = recv(zmq.NOBLOCK, copy=False)
                        except zmq.Again:
                            break
                        self._on_frames(frames)
                    # (No flush here: the handler's replies bring their own wake-up, and taking
                    # the outbox lock now, while the handler wants it, halved round trips.)
                    self._hand_over()
                self._tick(time.monotonic_ns())
        except zmq.ContextTerminated:
            pass
        except Exception:
            logger.exception("%s: the I/O thread failed", self.name)
        finally:
            if self._monitor is not None:
                self._socket.disable_monitor()
                self._monitor.close(0)
            self._socket.close(0)

    def _on_monitor_event(self, event: dict) -> None:
        pass

    def _flush_outbox(self) -> None:
        """Send what waits, oldest first, until the outbox is empty or the socket is full."""
        while not self._out_blocked:
            with self._room:
                if not self._outbox:
                    self._wake_pending = False  # under the lock: the next sender wakes us again
                    return
                batch = list(itertools.islice(self._outbox, 256))
            sent = 0
            for identity, data in batch:
                if not self._try_send(identity, data):
                    self._out_blocked = True
                    break
                sent += 1
            with self._room:
                for _ in range(sent):
                    self._outbox.popleft()
                if self._senders_waiting:
                    self._room.notify_all()

    def _try_send(self, identity: bytes | None, data: bytes) -> bool:
        """False: the socket will not take it now (try again on POLLOUT); True otherwise."""
        try:
            if identity is None:
                self._socket.send(data, zmq.NOBLOCK)
            else:
                self._socket.send_multipart((identity, data), zmq.NOBLOCK)
        except zmq.Again:  # a DEALER at its high-water mark or with no connection yet
            return False
        except zmq.ZMQError as exc:  # ROUTER_MANDATORY is off; this is a closing socket
            logger.debug("%s: send failed: %s", self.name, exc)
            return True
        self._sent += 1  # written by the I/O thread only
        return True

    def _send_now(self, identity: bytes | None, data: bytes, *, droppable: bool = False) -> None:
        """From the I/O thread: send now, behind what already waits. A ``droppable`` message
        (a heartbeat: stale by the next tick) is dropped rather than queued."""
        if not self._out_blocked and not self._outbox and self._try_send(identity, data):
            return
        if droppable:
            logger.debug("%s: socket full or peer gone; heartbeat dropped", self.name)
            return
        with self._room:  # no limit here: the I/O thread must never block on its own outbox
            self._outbox.append((identity, data))

    def _send_error(self, identity: bytes | None, code: ErrorCode, text: str, reply_to: int | None) -> None:
        with self._stats_lock:
            self._errors_sent[code.value] += 1
        self._send_now(identity, encode(Error(code.value, text[:1000]), reply_to=reply_to))

    def _on_payload(self, identity: bytes | None, payload: zmq.Frame, peer: Peer) -> None:
        self._received += 1  # written by the I/O thread only
        try:
            envelope = decode_envelope(payload.bytes, self._max_bytes)
        except ProtocolError as exc:
            logger.debug("%s: refused a message from %r: %s", self.name, peer, exc)
            self._send_error(identity, exc.code, str(exc), exc.request_id)
            return
        self._heard(peer)
        message = envelope.message
        if envelope.reply_to is not None:
            with self._pending_lock:
                pending = self._pending.get(envelope.reply_to)
            if pending is None:
                with self._stats_lock:
                    self._unmatched += 1
            else:
                pending.reply = envelope
                pending.done.set()
            return
        if isinstance(message, Heartbeat):
            self._on_heartbeat(identity, message)
            return
        if isinstance(message, Error):  # an error that answers nothing: log, never reply to it
            logger.warning("%s: error from %r: %s: %s", self.name, peer, message.code, message.message)
            return
        if message.TYPE not in self._handlers:
            self._send_error(
                identity,
                ErrorCode.UNSUPPORTED,
                f"{self.name} does not handle {message.TYPE!r} messages",
                envelope.id,
            )
            return
        if self._waiting + len(self._batch) >= HANDLER_QUEUE:
            self._send_error(
                identity, ErrorCode.FAILED, f"{self.name} is busy: {HANDLER_QUEUE} requests waiting", envelope.id
            )
            return
        self._batch.append((envelope, peer))
        if not self._waiting:  # an idle handler starts at once (latency); a busy one gets the drain's batch
            self._hand_over()

    def _wait_for_handler(self) -> None:
        """Back-pressure: with the handler's queue nearly full, give it a moment to catch up
        before reading more (ZeroMQ, then TCP, hold the rest: nothing is lost). A handler
        stuck longer than that gets "busy" errors for the excess, and heartbeats stay served."""
        if self._waiting + RECV_BATCH <= HANDLER_QUEUE:
            return
        deadline = time.monotonic() + HANDLER_STALL_S
        while self._waiting + RECV_BATCH > HANDLER_QUEUE and not self._closing.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._handled.clear()
            self._io_waiting = True
            if self._waiting + RECV_BATCH > HANDLER_QUEUE:
                self._handled.wait(min(left, 0.005))
            self._io_waiting = False

    def _hand_over(self) -> None:
        """This drain's requests to the handler thread, in one hand-off."""
        if not self._batch:
            return
        batch, self._batch = self._batch, []
        with self._waiting_lock:
            self._waiting += len(batch)
        self._work.put(batch)

    def _handler_loop(self) -> None:
        while True:
            batch = self._work.get()
            if batch is None:
                return
            try:
                for item in batch:
                    if not self._handle(*item) or self._closing.is_set():
                        return  # closing: stop after the request it was on (its reply goes out)
            finally:
                with self._waiting_lock:
                    self._waiting -= len(batch)
                if self._io_waiting:
                    self._handled.set()  # the I/O thread waits for room

    def _handle(self, envelope: Envelope, peer: Peer) -> bool:
        """Run one request's handler and queue its reply; False once the endpoint closes."""
        message = envelope.message
        identity = None if self._socket_type == zmq.DEALER else peer.identity
        try:
            reply = self._handlers[message.TYPE](message, peer)
            if reply is not None and envelope.id is not None:
                self._queue(identity, encode(reply, reply_to=envelope.id))
        except (CommandFailed, ProtocolError) as exc:
            self._queue_error(identity, exc.code, str(exc), envelope.id)
        except RuntimeError as exc:
            if self._closing.is_set():
                return False
            self._handler_crashed(identity, message, exc, envelope.id)
        except Exception as exc:
            self._handler_crashed(identity, message, exc, envelope.id)
        return True

    def _handler_crashed(self, identity: bytes | None, message: Message, exc: Exception, request_id: int | None) -> None:
        logger.exception("%s: the handler for %r failed", self.name, message.TYPE)
        with self._stats_lock:
            self._handler_failures += 1
        self._queue_error(identity, ErrorCode.INTERNAL, f"the handler for {message.TYPE!r} failed: {exc!r}", request_id)

    def _queue_error(self, identity: bytes | None, code: ErrorCode, text: str, reply_to: int | None) -> None:
        with self._stats_lock:
            self._errors_sent[code.value] += 1
        try:
            self._queue(identity, encode(Error(code.value, text[:1000]), reply_to=reply_to))
        except RuntimeError:
            logger.debug("%s: closed before the error reply could go out", self.name)
        except ControlTimeout as exc:
            logger.warning("%s: an error reply could not go out: %s", self.name, exc)

    # hooks
    def _on_frames(self, frames: list[zmq.Frame]) -> None:
        raise NotImplementedError

    def _heard(self, peer: Peer) -> None:
        raise NotImplementedError

    def _on_heartbeat(self, identity: bytes | None, message: Heartbeat) -> None:
        raise NotImplementedError

    def _tick(self, now_ns: int) -> None:
        raise NotImplementedError

    # -- lifetime -----------------------------------------------------------------------

    def close(self) -> None:
        """Stop both threads and close the socket; idempotent."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._work.put(None)
        with self._room:
            self._room.notify_all()  # senders blocked for room see the close
        me = threading.current_thread()
        if self._handler_thread is not None and self._handler_thread is not me:
            self._handler_thread.join()  # it finishes the request it is on and queues its reply
        # What waits in the outbox (that reply, a last telemetry) goes out before the socket
        # closes: a "shutdown" answered and then lost was a peer's 30 s timeout.
        deadline = time.monotonic() + CLOSE_FLUSH_S
        self._wake()
        while self._io_thread is not None and self._io_thread is not me and time.monotonic() < deadline:
            with self._room:
                if not self._outbox:
                    break
            time.sleep(0.002)
        self._stop_io.set()
        self._wake()
        if self._io_thread is not None and self._io_thread is not me:
            self._io_thread.join()
        self._close_sockets()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _user_id(frame: zmq.Frame) -> str | None:
    try:
        return frame.get("User-Id")
    except zmq.ZMQError:
        return None


class ControlServer(_ControlEndpoint):
    """Binds ``endpoint`` (``tcp://127.0.0.1:0`` picks a free port: see ``.endpoint``).

    With ``keys`` the socket is a CURVE server and a ZAP authenticator admits only the
    client keys in ``keys.allowed_clients``: a peer without an allowed key never gets a
    message through (its handshake fails; no handler ever sees it).
    """

    _socket_type = zmq.ROUTER

    def __init__(
        self,
        endpoint: str,
        handlers: Mapping[type[Message], Handler] | None = None,
        *,
        keys: CurveServerKeys | None = None,
        heartbeat_interval_s: float = DEFAULT_HEARTBEAT_S,
        peer_timeout_s: float | None = None,
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        name: str = "control-server",
    ) -> None:
        super().__init__(
            handlers,
            heartbeat_interval_s=heartbeat_interval_s,
            peer_timeout_s=peer_timeout_s,
            max_message_bytes=max_message_bytes,
            name=name,
        )
        self._peers: dict[bytes, tuple[Peer, int, bool]] = {}  # identity -> (peer, last heard, alive)
        self._peer_lock = threading.Lock()
        self._peer_objects: dict[tuple[bytes, str | None], Peer] = {}  # I/O thread only
        self._peer_events: Listeners[PeerEvent] = Listeners(f"{name} peers")
        try:
            if keys is not None:
                self._authenticator = start_authenticator(self._context, keys)
                self._socket.curve_secretkey = keys.secret
                self._socket.curve_publickey = keys.public
                self._socket.curve_server = True
            self._socket.bind(endpoint)
            self.endpoint: str = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        except Exception:
            self._socket.close(0)
            self._close_sockets()
            raise
        self.curve = keys is not None
        self._start_threads()

    def request(self, peer: Peer | bytes, message: Message, timeout_s: float = DEFAULT_TIMEOUT_S) -> Message:
        """Send ``message`` to a connected peer and wait for its reply.

        Raises :class:`RemoteError` for an error reply, :class:`ControlTimeout` for none."""
        return self._request(_identity(peer), message, timeout_s)

    def send(self, peer: Peer | bytes, message: Message) -> None:
        """Send ``message`` to a peer, wanting no reply."""
        self._queue(_identity(peer), encode(message))

    def peers(self) -> tuple[PeerInfo, ...]:
        """Every peer heard from (lost ones too, until they are long gone)."""
        with self._peer_lock:
            return tuple(PeerInfo(p, heard, alive) for p, heard, alive in self._peers.values())

    def subscribe_peers(self, listener: Listener) -> Subscription:
        """``listener(PeerEvent)`` when a peer is first heard or stops being heard."""
        return self._peer_events.subscribe(listener)

    def _on_frames(self, frames: list[zmq.Frame]) -> None:
        identity = frames[0].bytes
        key = (identity, _user_id(frames[-1]) if self.curve else None)
        peer = self._peer_objects.get(key)
        if peer is None:  # one Peer per connection and key, not one per message
            if len(self._peer_objects) > 4096:
                self._peer_objects.clear()
            peer = self._peer_objects[key] = Peer(*key)
        if len(frames) != 2:
            with self._stats_lock:
                self._received += 1
            self._send_error(
                identity, ErrorCode.MALFORMED, f"a message is one frame, got {len(frames) - 1}", None
            )
            return
        self._on_payload(identity, frames[1], peer)

    def _heard(self, peer: Peer) -> None:
        with self._peer_lock:
            known = self._peers.get(peer.identity)
            self._peers[peer.identity] = (peer, time.monotonic_ns(), True)
        if known is None or not known[2]:
            self._peer_events.emit(PeerEvent(peer, "joined"))

    def _on_heartbeat(self, identity: bytes | None, message: Heartbeat) -> None:
        self._send_now(identity, encode(Heartbeat(time.monotonic_ns())), droppable=True)

    def _tick(self, now_ns: int) -> None:
        timeout_ns = int(self.peer_timeout_s * 1e9)
        lost = []
        with self._peer_lock:
            for identity, (peer, heard, alive) in list(self._peers.items()):
                if alive and now_ns - heard > timeout_ns:
                    self._peers[identity] = (peer, heard, False)
                    lost.append(peer)
                elif not alive and now_ns - heard > 100 * timeout_ns:
                    del self._peers[identity]  # a long-gone connection: forget it
        for peer in lost:
            self._peer_events.emit(PeerEvent(peer, "lost"))


def _identity(peer: Peer | bytes) -> bytes:
    return peer.identity if isinstance(peer, Peer) else peer


class ControlClient(_ControlEndpoint):
    """Connects to a :class:`ControlServer` at ``endpoint``; heartbeats every interval.

    With ``keys`` it is a CURVE client (its key pair, and the server's public key, which
    also proves the server is the real one). ``server_alive`` says whether the server was
    heard within the timeout; ZeroMQ reconnects by itself when the server comes back.
    """

    _socket_type = zmq.DEALER

    def __init__(
        self,
        endpoint: str,
        handlers: Mapping[type[Message], Handler] | None = None,
        *,
        keys: CurveClientKeys | None = None,
        heartbeat_interval_s: float = DEFAULT_HEARTBEAT_S,
        server_timeout_s: float | None = None,
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        name: str = "control-client",
    ) -> None:
        super().__init__(
            handlers,
            heartbeat_interval_s=heartbeat_interval_s,
            peer_timeout_s=server_timeout_s,
            max_message_bytes=max_message_bytes,
            name=name,
        )
        self._last_heard_ns: int | None = None
        self._next_heartbeat_ns = 0
        self._connections = 0
        try:
            # every completed handshake is a connection: a server that restarted faster than
            # the heartbeat timeout is told by a new one, not by silence
            self._monitor = self._socket.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED)
            if keys is not None:
                self._socket.curve_secretkey = keys.secret
                self._socket.curve_publickey = keys.public
                self._socket.curve_serverkey = keys.server_public
            self._socket.connect(endpoint)
        except Exception:
            if self._monitor is not None:
                self._monitor.close(0)
            self._socket.close(0)
            self._close_sockets()
            raise
        self.endpoint = endpoint
        self._start_threads()

    def request(self, message: Message, timeout_s: float = DEFAULT_TIMEOUT_S) -> Message:
        """Send ``message`` to the server and wait for its reply.

        Raises :class:`RemoteError` for an error reply, :class:`ControlTimeout` for none."""
        return self._request(None, message, timeout_s)

    def send(self, message: Message) -> None:
        """Send ``message`` to the server, wanting no reply (telemetry, sync records)."""
        self._queue(None, encode(message))

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are: for tests of what a server does with garbage."""
        self._queue(None, data)

    @property
    def last_heard_ns(self) -> int | None:
        return self._last_heard_ns

    @property
    def connections(self) -> int:
        """Handshakes completed with a server so far (ZeroMQ reconnects by itself: a number
        that grows means a new connection, e.g. a restarted server that has not seen us)."""
        return self._connections

    def _on_monitor_event(self, event: dict) -> None:
        if event["event"] == zmq.EVENT_HANDSHAKE_SUCCEEDED:
            self._connections += 1

    @property
    def server_alive(self) -> bool:
        heard = self._last_heard_ns
        return heard is not None and time.monotonic_ns() - heard <= self.peer_timeout_s * 1e9

    def wait_for_server(self, timeout_s: float) -> bool:
        """Block until the server has answered a heartbeat (a handshake, not a sleep)."""
        deadline = time.monotonic() + timeout_s
        while not self.server_alive:
            if time.monotonic() > deadline:
                return False
            self._closing.wait(min(0.005, self.heartbeat_interval_s))
        return True

    def _on_frames(self, frames: list[zmq.Frame]) -> None:
        if len(frames) != 1:
            with self._stats_lock:
                self._received += 1
            logger.warning("%s: a %d-frame message from the server was dropped", self.name, len(frames))
            return
        self._on_payload(None, frames[0], Peer(b"", None))

    def _heard(self, peer: Peer) -> None:
        self._last_heard_ns = time.monotonic_ns()

    def _on_heartbeat(self, identity: bytes | None, message: Heartbeat) -> None:
        pass  # the server's answer to ours: _heard already noted it

    def _tick(self, now_ns: int) -> None:
        if now_ns >= self._next_heartbeat_ns:
            self._next_heartbeat_ns = now_ns + int(self.heartbeat_interval_s * 1e9)
            self._send_now(None, encode(Heartbeat(now_ns)), droppable=True)
