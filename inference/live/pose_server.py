"""The pose server: detections from every worker -> one 3D pose per trigger index.

Each finished trigger index (see :mod:`.assembler`) is triangulated (RANSAC, left/right
resolution with the MACAQUE skeleton), refined by the causal refiner and published on
the pose stream, also when some views were late or missing: each landmark carries the
number of views that support it (0 where the refiner carried it across a gap, with
confidence 0; NaN position and confidence where it is unknown). Trigger indices no worker
reported are not published (counted as ``indices_missing``).

The published ``trigger_time_ns`` is the earliest host receive time of the index's
frames (CLOCK_REALTIME of the camera host): the pulse edge plus exposure and transfer.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
import zmq

from inference.geometry import MACAQUE, Rig, triangulate
from inference.live.assembler import (
    DEFAULT_DEADLINE_MS,
    DEFAULT_WORKER_TIMEOUT_S,
    IndexAssembler,
    PendingIndex,
)
from inference.live.detections_wire import (
    MAX_MESSAGE_BYTES,
    Detections,
    DetectionWireError,
    decode_message,
    views_to_arrays,
)
from inference.stream import AnimalPose, PosePublisher, StreamMeta

log = logging.getLogger(__name__)

MAX_FILL_FRAMES = (
    3  # a gap of up to this many indices is bridged in the refiner; longer restarts it
)
_LOG_FIRST_BAD = 10
_LOG_EVERY_BAD = 1000


@dataclass(frozen=True)
class PoseServerConfig:
    rig: Rig  # the calibration, every camera of the studio
    detections_endpoint: str  # bound here (PULL)
    pose_stream_endpoint: str  # bound here (XPUB)
    session: str = ""
    deadline_ms: float = DEFAULT_DEADLINE_MS
    worker_timeout_s: float = DEFAULT_WORKER_TIMEOUT_S
    refine: bool = True
    lag_frames: int = 0  # 0: every pose published as soon as its index finishes
    rig_digest: str | None = None
    calibration_digest: str | None = None
    timings_path: Path | None = None  # one JSON line of timings per published pose


@dataclass(frozen=True)
class PoseServerCounters:
    published: int
    complete: int
    partial: int
    late: int
    malformed: int
    indices_missing: int
    live_hosts: tuple[str, ...]
    publisher_dropped: int
    worker_dropped: dict[str, int]  # per host, from its latest status: indices it skipped, behind


class PoseServer:
    def __init__(self, config: PoseServerConfig, *, context: zmq.Context | None = None) -> None:
        self.config = config
        self.rig = config.rig
        self.names = self.rig.names
        self._assembler = IndexAssembler(
            deadline_ms=config.deadline_ms, worker_timeout_s=config.worker_timeout_s
        )
        self._context = context or zmq.Context.instance()
        self._pull = self._context.socket(zmq.PULL)
        self._pull.setsockopt(zmq.LINGER, 0)
        self._pull.setsockopt(
            zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES
        )  # oversize: the peer is disconnected
        try:
            self._pull.bind(config.detections_endpoint)
        except zmq.ZMQError as exc:
            self._pull.close()
            raise ValueError(
                f"detections endpoint {config.detections_endpoint!r}: cannot bind ({exc})"
            ) from None
        self.detections_endpoint = self._pull.getsockopt_string(zmq.LAST_ENDPOINT)
        meta = StreamMeta.for_skeleton(
            MACAQUE, rig_digest=config.rig_digest, calibration_digest=config.calibration_digest
        )
        try:
            self.publisher = PosePublisher(
                config.pose_stream_endpoint,
                session=config.session,
                meta=meta,
                context=self._context,
            )
        except Exception:
            self._pull.close()
            raise
        self.pose_stream_endpoint = self.publisher.endpoint
        self._refiner = self._new_refiner() if config.refine else None
        self._waiting: deque[tuple[PendingIndex, dict]] = (
            deque()
        )  # indices inside the refiner's lag
        self._last_index: int | None = None
        self._published = self._malformed = self._missing = 0
        self._timings: IO[str] | None = None
        if config.timings_path is not None:
            self._timings = open(config.timings_path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self._stopped = False

    def _new_refiner(self):
        from inference.geometry import CausalRefiner

        return CausalRefiner(
            self.rig,
            lag_frames=self.config.lag_frames,
            window_frames=max(15, self.config.lag_frames + 1),
            skeleton=MACAQUE,
        )

    # -- the caller's side ------------------------------------------------------------

    def stop(self) -> None:
        self._stopped = True

    def status(self) -> PoseServerCounters:
        a = self._assembler.status(time.monotonic_ns())
        p = self.publisher.status()
        return PoseServerCounters(
            self._published, a.complete, a.partial, a.late, self._malformed, self._missing,
            a.live_hosts, p.dropped,
            {h: s.dropped for h, s in sorted(self._assembler.statuses().items())},
        )  # fmt: skip

    def close(self) -> None:
        self._pull.close()
        self.publisher.close()
        if self._timings is not None:
            self._timings.close()
            self._timings = None

    def run(self, duration_s: float | None = None) -> None:
        """Serve until :meth:`stop` (or for ``duration_s``)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        poller = zmq.Poller()
        poller.register(self._pull, zmq.POLLIN)
        while not self._stopped and (end is None or time.monotonic() < end):
            now = time.monotonic_ns()
            deadline = self._assembler.next_deadline_ns()
            wait_ms = 50.0 if deadline is None else max(0.0, (deadline - now) / 1e6)
            if poller.poll(min(wait_ms, 50.0)):
                while True:
                    try:
                        payload = self._pull.recv(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self.handle(payload)
            for pending in self._assembler.expire(time.monotonic_ns()):
                self._finish(pending)

    def handle(self, payload: bytes) -> None:
        """One message from a worker: decoded, checked, filed; a bad one is counted and logged."""
        now, wall = time.monotonic_ns(), time.time_ns()
        try:
            message = decode_message(payload)
            if isinstance(message, Detections):
                unknown = [v.camera for v in message.views if v.camera not in self.rig.names]
                if unknown:
                    raise DetectionWireError(
                        f"detection message from {message.host!r}: camera {unknown[0]!r} is not in the calibration"
                    )
        except DetectionWireError as exc:
            self._malformed += 1
            if self._malformed <= _LOG_FIRST_BAD or self._malformed % _LOG_EVERY_BAD == 0:
                log.warning("rejected a detection message (%d so far): %s", self._malformed, exc)
            return
        if isinstance(message, Detections):
            for pending in self._assembler.add(message, now, wall):
                self._finish(pending)
        else:
            self._assembler.seen(message, now)

    # -- one trigger index ------------------------------------------------------------

    def _finish(self, pending: PendingIndex) -> None:
        k = pending.trigger_index
        if self._last_index is not None and k > self._last_index + 1:
            gap = k - self._last_index - 1
            self._missing += gap
            if self._refiner is not None:
                if gap <= MAX_FILL_FRAMES:
                    for _ in range(gap):
                        self._push_refiner(None, None, None)
                else:
                    self._flush_refiner()
        self._last_index = k
        t0 = time.monotonic_ns()
        points, confidence = views_to_arrays(list(pending.views.values()), self.names)
        result = triangulate(points, self.rig, confidence, skeleton=MACAQUE, mode="robust")
        t1 = time.monotonic_ns()
        fitted_conf = result.relabel(confidence)
        inlier_conf = np.where(result.inliers, np.nan_to_num(fitted_conf), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_conf = inlier_conf.sum(axis=0) / result.n_inliers
        timing = {
            "trigger_index": k,
            "receive_wall_ns": min(r.receive_wall_ns for r in pending.reports),
            "tap_ns": max(r.timing.tap_ns for r in pending.reports),
            "crop_ns": max(r.timing.crop_ns for r in pending.reports),
            "model_ns": max(r.timing.model_ns for r in pending.reports),
            "in_flight_ns": max(
                w - r.sent_wall_ns
                for r, w in zip(pending.reports, pending.received_ns, strict=True)
            ),
            "assemble_ns": t0 - pending.first_ns,
            "triangulate_ns": t1 - t0,
            "views": len(pending.views),
            "hosts": sorted(pending.hosts),
        }
        item = (pending, timing, result, mean_conf)
        if self._refiner is None:
            self._publish(item, result.points3d, t1)
        else:
            self._push_refiner(points, result, confidence, item)

    def _push_refiner(self, points, result, confidence, item=None) -> None:
        t0 = time.monotonic_ns()
        n_views, n_landmarks = len(self.names), MACAQUE.n_landmarks
        if result is None:  # a bridged gap: no evidence, the refiner carries the landmarks
            points = np.full((n_views, n_landmarks, 2), math.nan)
            refined = self._refiner.push(points, np.full((n_landmarks, 3), math.nan))
        else:
            refined = self._refiner.push(points, result, confidence)
        self._waiting.append(item)
        if refined is not None:
            out = self._waiting.popleft()
            if out is not None:
                self._publish(out, refined, t0)

    def _flush_refiner(self) -> None:
        t0 = time.monotonic_ns()
        for refined in self._refiner.flush():
            out = self._waiting.popleft()
            if out is not None:
                self._publish(out, refined, t0)
        self._waiting.clear()

    def _publish(self, item, points3d: np.ndarray, t_start: int) -> None:
        pending, timing, result, mean_conf = item
        points3d = np.asarray(points3d, dtype=np.float64)
        known = np.all(np.isfinite(points3d), axis=-1)
        views = np.where(result.valid, result.n_inliers, 0).clip(0, 255)
        confidence = np.where(result.valid, mean_conf, 0.0)
        confidence = np.where(known, np.clip(confidence, 0.0, 1.0), np.nan)
        animal = AnimalPose(0, points3d, confidence.astype(np.float32), views.astype(np.uint8))
        t_refined = time.monotonic_ns()
        self.publisher.publish(pending.trigger_index, int(timing["receive_wall_ns"]), [animal])
        self._published += 1
        if self._timings is not None:
            timing = timing | {"refine_ns": t_refined - t_start, "publish_wall_ns": time.time_ns()}
            self._timings.write(json.dumps(timing) + "\n")
            self._timings.flush()
