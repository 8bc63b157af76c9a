"""The live pose worker: one host's live tap -> 2D detections per trigger index.

Loop: find the trigger index to do next (the newest one when the worker has fallen more
than ``max_behind`` indices behind: the skipped ones are counted as dropped, never queued),
assemble its frames across the host's cameras (the first frame starts an
``assemble_ms`` window for the others), choose each view's crop from the animal's 3D
estimate (the newest pose of the stream, or the foreground centroid when tracking is
lost), run every crop of the index as one batch, map the peaks back to full-frame
distorted pixels and push one ``detections`` message to the pose server.

The tap is read-only shared memory: however slow the worker is, the local server's
writer never waits for it. A frame overwritten while it was being cropped is left out
(counted as ``overwritten``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zmq

from acquisition.cameras.protocol import PixelFormat
from acquisition.livetap import LiveTapReader, TapFrame
from inference.geometry.camera import Camera
from inference.live.detections_wire import (
    Detections,
    ViewDetection,
    WorkerStatus,
    WorkerTiming,
    encode_detections,
    encode_worker_status,
)
from inference.model import CropBox, PoseModel, crop_frame
from inference.model.crops import crop_image
from inference.workers.crop_plan import AnimalEstimate, estimate_from_pose, plan_crops
from inference.workers.foreground import ForegroundLocator

log = logging.getLogger(__name__)

DEFAULT_ASSEMBLE_MS = 15.0
DEFAULT_MAX_BEHIND = 2
DEFAULT_POSE_MAX_AGE = 5  # trigger indices: an older pose means tracking is lost
DEFAULT_STATUS_INTERVAL_S = 0.5
SEND_HWM = 64
_IDLE_S = 0.0002


@dataclass(frozen=True)
class WorkerConfig:
    host: str
    cameras: tuple[Camera, ...]  # this host's calibrated cameras, tap names = camera names
    model_path: Path
    detections_endpoint: str  # the pose server's PULL socket (connected here)
    pose_stream_endpoint: str | None = None  # for the last pose (tracking); None: masks only
    tap_prefix: str | None = None  # default: the host name
    tap_directory: str = "/dev/shm"
    threads: int = 1
    providers: tuple[str, ...] = ("CPUExecutionProvider",)
    assemble_ms: float = DEFAULT_ASSEMBLE_MS
    max_behind: int = DEFAULT_MAX_BEHIND
    pose_max_age: int = DEFAULT_POSE_MAX_AGE
    status_interval_s: float = DEFAULT_STATUS_INTERVAL_S

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ValueError(f"host {self.host!r} has no calibrated cameras to work on")
        if not self.assemble_ms > 0:
            raise ValueError(f"assemble_ms must be > 0, got {self.assemble_ms!r}")
        if not isinstance(self.max_behind, int) or self.max_behind < 0:
            raise ValueError(f"max_behind must be an integer >= 0, got {self.max_behind!r}")


@dataclass(frozen=True)
class WorkerCounters:
    """A snapshot of a worker (``PoseWorker.status()``)."""

    processed: int
    dropped: int
    incomplete: int
    overwritten: int
    send_dropped: int
    views_run: int
    last_index: int | None
    tracking: str  # "pose", "masks" or "lost"
    provider: str


class PoseWorker:
    """Run :meth:`run` in a thread or the main thread; :meth:`stop` ends it."""

    def __init__(self, config: WorkerConfig, *, context: zmq.Context | None = None) -> None:
        self.config = config
        self.model = PoseModel.load(
            config.model_path, threads=config.threads, providers=list(config.providers)
        )
        self.provider = self.model.session.get_providers()[0]
        self.names = [c.name for c in config.cameras]
        self.worker_id = f"{config.host}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._locator = ForegroundLocator(config.cameras)
        self._context = context or zmq.Context.instance()
        self._push = self._context.socket(zmq.PUSH)
        self._push.setsockopt(zmq.LINGER, 0)
        self._push.setsockopt(zmq.SNDHWM, SEND_HWM)
        self._push.connect(config.detections_endpoint)
        self._poses = None
        if config.pose_stream_endpoint:
            from inference.stream import PoseSubscriber

            self._poses = PoseSubscriber(config.pose_stream_endpoint, context=self._context)
        self._stop = threading.Event()
        self._reader: LiveTapReader | None = None
        self._estimate: AnimalEstimate | None = None
        self._seq = 0
        self._processed = self._dropped = self._incomplete = 0
        self._overwritten = self._send_dropped = self._views_run = 0
        self._last_index: int | None = None
        self._next_index: int | None = None  # where run() goes on
        self._last_status = 0.0
        self._last_published: dict[str, int] = {}
        self._last_progress = time.monotonic()

    # -- the caller's side ------------------------------------------------------------

    def stop(self) -> None:
        self._stop.set()

    def status(self) -> WorkerCounters:
        return WorkerCounters(
            self._processed, self._dropped, self._incomplete, self._overwritten,
            self._send_dropped, self._views_run, self._last_index, self._tracking(), self.provider,
        )  # fmt: skip

    def close(self) -> None:
        self._send_status(force=True)
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        if self._poses is not None:
            self._poses.close()
        self._push.close()

    # -- the loop ---------------------------------------------------------------------

    def run(self, max_indices: int | None = None) -> None:
        """Work until :meth:`stop` (or ``max_indices`` indices done, for tests and benchmarks)."""
        next_k = self._next_index
        done = 0
        while not self._stop.is_set() and (max_indices is None or done < max_indices):
            self._poll_poses()
            self._send_status()
            if not self._attach():
                continue
            newest = self._newest_index()
            if newest is None:
                time.sleep(_IDLE_S * 5)
                continue
            if next_k is None or next_k > newest + 1000:  # first index, or the tap restarted from 0
                next_k = newest
            if newest - next_k > self.config.max_behind:
                self._dropped += newest - next_k
                next_k = newest
            if next_k > newest:
                time.sleep(_IDLE_S)
                continue
            frames = self._reader.gather(next_k, timeout_s=self.config.assemble_ms / 1000.0)
            if frames:
                self.process(next_k, frames)
                done += 1
            else:
                self._dropped += 1  # every camera's slot already moved past it
            next_k += 1
            self._next_index = next_k

    def _attach(self) -> bool:
        """Open the taps (again, after a local-server restart replaced them)."""
        if self._reader is not None:
            now = time.monotonic()
            published = {n: self._reader.published(n) for n in self.names}
            if published != self._last_published:
                self._last_published = published
                self._last_progress = now
            elif now - self._last_progress > 2.0:
                log.info("live tap of host %s silent for 2 s: reopening it", self.config.host)
                self._reader.close()
                self._reader = None
                self._last_progress = now
            if self._reader is not None:
                return True
        prefix = self.config.tap_prefix or self.config.host
        try:
            self._reader = LiveTapReader(prefix, self.names, directory=self.config.tap_directory)
        except (FileNotFoundError, ValueError) as exc:
            if time.monotonic() - self._last_progress > 2.0:
                log.warning("waiting for the live tap: %s", exc)
                self._last_progress = time.monotonic()
            self._stop.wait(0.05)
            return False
        self._last_published = {}
        return True

    def _newest_index(self) -> int | None:
        newest = None
        for name in self.names:
            frame = self._reader.newest(name)
            if frame is not None and (newest is None or frame.trigger_index > newest):
                newest = frame.trigger_index
        return newest

    def _poll_poses(self) -> None:
        if self._poses is None:
            return
        while (pose := self._poses.try_receive()) is not None:
            if pose.animals:
                estimate = estimate_from_pose(pose.animals[0].positions, pose.trigger_index)
                if estimate is not None:
                    self._estimate = estimate

    def _tracking(self) -> str:
        if self._estimate is None:
            return "lost"
        return self._estimate.source

    # -- one trigger index ------------------------------------------------------------

    def process(self, trigger_index: int, frames: dict[str, TapFrame]) -> Detections:
        """Detections of one assembled trigger index, sent to the pose server."""
        t_gathered = time.monotonic_ns()
        first_receive = min(f.host_receive_ns for f in frames.values())
        estimate = self._choose_estimate(trigger_index, frames)
        cameras = [c for c in self.config.cameras if c.name in frames]
        boxes = (
            {}
            if estimate is None
            else plan_crops(cameras, estimate, self.model.contract.crop_scale)
        )
        size = self.model.input_size
        crops, used = [], []
        for name, box in boxes.items():
            frame = frames[name]
            crop = _crop_view(frame, box, size)
            if frame.valid():
                crops.append(crop)
                used.append(name)
            else:
                self._overwritten += 1
        t_cropped = time.monotonic_ns()
        views: list[ViewDetection] = []
        if crops:
            points, confidence = self.model.predict_crops(np.stack(crops))
            for name, p, c in zip(used, points, confidence, strict=True):
                views.append(ViewDetection(name, boxes[name].to_frame(p, size), c))
            self._views_run += len(crops)
        t_model = time.monotonic_ns()
        skipped = tuple(n for n in frames if n not in used)
        missing = tuple(n for n in self.names if n not in frames)
        offset = time.time_ns() - time.monotonic_ns()
        message = Detections(
            host=self.config.host,
            worker_id=self.worker_id,
            seq=self._seq,
            trigger_index=int(trigger_index),
            receive_wall_ns=max(0, first_receive + offset),
            sent_wall_ns=time.time_ns(),
            views=tuple(views),
            skipped=skipped,
            missing=missing,
            timing=WorkerTiming(
                tap_ns=max(0, t_gathered - first_receive),
                crop_ns=t_cropped - t_gathered,
                model_ns=t_model - t_cropped,
            ),
        )
        self._seq += 1
        self._send(encode_detections(message))
        self._processed += 1
        self._incomplete += bool(missing)
        self._last_index = int(trigger_index)
        return message

    def _choose_estimate(
        self, trigger_index: int, frames: dict[str, TapFrame]
    ) -> AnimalEstimate | None:
        """The last pose while it is fresh; else the foreground centroid of these frames."""
        estimate = self._estimate
        fresh = (
            estimate is not None
            and estimate.source == "pose"
            and 0 <= trigger_index - estimate.trigger_index <= self.config.pose_max_age
        )
        # The backgrounds keep learning while tracking (every 4th index) so that they are
        # ready when tracking is lost.
        if fresh and trigger_index % 4:
            return estimate
        centroids = {}
        for name, frame in frames.items():
            centroid = self._locator.update(name, frame.pixels)
            if centroid is not None and frame.valid():
                centroids[name] = centroid
        if fresh:
            return estimate
        located = self._locator.locate(centroids, trigger_index)
        if located is not None:
            self._estimate = located
        elif (
            estimate is not None
            and trigger_index - estimate.trigger_index > self.config.pose_max_age
        ):
            self._estimate = None
        return self._estimate

    # -- sending ----------------------------------------------------------------------

    def _send(self, payload: bytes) -> None:
        try:
            self._push.send(payload, zmq.NOBLOCK)
        except zmq.Again:
            self._send_dropped += 1  # no pose server connected, or it is not reading

    def _send_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < self.config.status_interval_s:
            return
        self._last_status = now
        status = WorkerStatus(
            host=self.config.host,
            worker_id=self.worker_id,
            sent_wall_ns=time.time_ns(),
            cameras=tuple(self.names),
            provider=self.provider,
            processed=self._processed,
            dropped=self._dropped,
            incomplete=self._incomplete,
            send_dropped=self._send_dropped,
        )
        with contextlib.suppress(zmq.ZMQError):
            self._send(encode_worker_status(status))


def _crop_view(frame: TapFrame, box: CropBox, size: int) -> np.ndarray:
    """(size, size, 3) RGB crop as ``crop_frame`` makes it; a Mono8 frame is cropped
    before its grey is replicated into three channels (the same pixels, without
    converting the whole frame first)."""
    if frame.pixel_format == PixelFormat.MONO8.value:
        return np.repeat(crop_image(frame.pixels, box, size)[..., None], 3, axis=-1)
    return crop_frame(frame.pixels, PixelFormat(frame.pixel_format), box, size)


def host_cameras(
    calibration: Sequence[Camera], rig_names: Sequence[str], host: str
) -> tuple[Camera, ...]:
    """The calibrated cameras among ``rig_names`` (the host's rig cameras), in rig order."""
    by_name = {c.name: c for c in calibration}
    missing = [n for n in rig_names if n not in by_name]
    if missing:
        raise ValueError(f"host {host!r}: cameras {', '.join(missing)} are not in the calibration")
    return tuple(by_name[n] for n in rig_names)
