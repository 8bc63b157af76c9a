"""The Python client of the pose stream: typed, validated poses from a SUB socket."""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import zmq

from inference.stream.messages import (
    META_TOPIC,
    POSE_TOPIC,
    MessageError,
    Pose,
    StreamMeta,
    decode_meta,
    decode_pose,
)

log = logging.getLogger(__name__)

DEFAULT_RCVHWM = 1000
_LOG_FIRST_BAD = 10  # then one line per _LOG_EVERY_BAD, so garbage cannot flood the log
_LOG_EVERY_BAD = 1000


@dataclass(frozen=True)
class SubscriberStatus:
    """A snapshot of one subscriber: what it read, rejected and lost."""

    endpoint: str
    received: int  # valid pose messages yielded
    meta_received: int
    rejected: int  # messages that broke the spec: logged and skipped
    lost: int  # pose messages the publisher sent that never arrived here (gaps in seq)
    last_seq: int | None
    last_error: str | None


class PoseSubscriber:
    """Connect to a pose stream and yield :class:`Pose` objects.

    ``receive(timeout_s)`` returns the next pose or raises ``TimeoutError``;
    ``try_receive()`` returns ``None`` when none is waiting; iterating yields poses until
    closed. A message that breaks the spec is counted in ``status().rejected``, logged
    (the reason, once per kind of failure up to a limit) and skipped. ``meta`` is the
    latest meta message (``None`` until one has arrived); poses are checked against its
    landmark count.
    """

    def __init__(
        self,
        endpoint: str,
        *,
        rcvhwm: int = DEFAULT_RCVHWM,
        context: zmq.Context | None = None,
    ) -> None:
        if not isinstance(rcvhwm, int) or rcvhwm < 1:
            raise ValueError(f"rcvhwm {rcvhwm!r}: expected a positive integer (messages)")
        self.endpoint = endpoint
        self._socket = (context or zmq.Context.instance()).socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.RCVHWM, rcvhwm)
        try:
            self._socket.connect(endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise ValueError(f"pose stream endpoint {endpoint!r}: cannot connect ({exc})") from None
        # meta first: the publisher answers this subscription with a meta message
        self._socket.setsockopt(zmq.SUBSCRIBE, META_TOPIC)
        self._socket.setsockopt(zmq.SUBSCRIBE, POSE_TOPIC)
        self._meta: StreamMeta | None = None
        self._received = 0
        self._meta_received = 0
        self._rejected = 0
        self._lost = 0
        self._last_seq: int | None = None
        self._last_error: str | None = None
        self._pending: deque[Pose] = deque()  # poses read while waiting for meta

    @property
    def meta(self) -> StreamMeta | None:
        return self._meta

    def status(self) -> SubscriberStatus:
        return SubscriberStatus(
            endpoint=self.endpoint,
            received=self._received,
            meta_received=self._meta_received,
            rejected=self._rejected,
            lost=self._lost,
            last_seq=self._last_seq,
            last_error=self._last_error,
        )

    def receive(self, timeout_s: float | None = None) -> Pose:
        """The next valid pose; ``TimeoutError`` if none within ``timeout_s`` (None: wait)."""
        if self._pending:
            return self._pending.popleft()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            remaining_ms = None if deadline is None else max(0, int((deadline - time.monotonic()) * 1000))
            if not self._socket.poll(remaining_ms, zmq.POLLIN):
                raise TimeoutError(f"no pose from {self.endpoint} within {timeout_s} s")
            pose = self._read_one()
            if pose is not None:
                return pose

    def try_receive(self) -> Pose | None:
        """The next valid pose waiting, or ``None`` (skipping bad messages on the way)."""
        if self._pending:
            return self._pending.popleft()
        while self._socket.poll(0, zmq.POLLIN):
            pose = self._read_one()
            if pose is not None:
                return pose
        return None

    def wait_for_meta(self, timeout_s: float) -> StreamMeta:
        """Read until a meta message has arrived (poses read meanwhile are kept in order)."""
        deadline = time.monotonic() + timeout_s
        while self._meta is None:
            remaining_ms = max(0, int((deadline - time.monotonic()) * 1000))
            if not self._socket.poll(remaining_ms, zmq.POLLIN):
                raise TimeoutError(f"no meta from {self.endpoint} within {timeout_s} s")
            pose = self._read_one()
            if pose is not None:
                self._pending.append(pose)
        return self._meta

    def __iter__(self) -> Iterator[Pose]:
        while not self._socket.closed:
            yield self.receive()

    def close(self) -> None:
        self._socket.close()

    def __enter__(self) -> PoseSubscriber:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _read_one(self) -> Pose | None:
        frames = self._socket.recv_multipart(zmq.NOBLOCK)
        received_ns = time.time_ns()
        try:
            if len(frames) != 2:
                raise MessageError(f"{len(frames)} frames: expected 2 (topic, body)")
            topic, payload = frames
            if topic == META_TOPIC:
                self._meta = decode_meta(payload)
                self._meta_received += 1
                return None
            if topic != POSE_TOPIC:
                raise MessageError(f"topic {topic[:20]!r}: expected b'pose' or b'meta'")
            n = len(self._meta.landmarks) if self._meta is not None else None
            pose = decode_pose(payload, received_ns=received_ns, **({} if n is None else {"n_landmarks": n}))
        except MessageError as exc:
            self._reject(str(exc))
            return None
        if self._last_seq is not None and pose.seq > self._last_seq + 1:
            self._lost += pose.seq - self._last_seq - 1
        self._last_seq = pose.seq
        self._received += 1
        return pose

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self._last_error = reason
        if self._rejected <= _LOG_FIRST_BAD or self._rejected % _LOG_EVERY_BAD == 0:
            log.warning(
                "pose stream %s: skipped a bad message (%d so far): %s", self.endpoint, self._rejected, reason
            )
