"""The demo's judge: every published pose against the simulated scene's ground truth, and
the time from each trigger pulse to its pose.

Pulse edges come from the simulated TTL wire (``CLOCK_MONOTONIC`` of this machine), poses
from the pose stream (received on ``CLOCK_REALTIME``); one offset measured at start maps
one clock onto the other (both are this machine's). The pose server's timings file
(``--timings``) gives the breakdown of each pose's latency.
"""

from __future__ import annotations

import json
import pathlib
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from inference.geometry.skeleton import MACAQUE
from inference.stream import Pose


def percentiles_ms(values_ns: list[int] | np.ndarray) -> dict[str, float | None]:
    """p50 / p99 in ms (None for no values)."""
    values = np.asarray(values_ns, dtype=np.float64)
    if values.size == 0:
        return {"p50": None, "p99": None}
    p50, p99 = np.percentile(values, [50, 99]) / 1e6
    return {"p50": round(float(p50), 2), "p99": round(float(p99), 2)}


@dataclass
class PoseScore:
    trigger_index: int
    positions: np.ndarray  # (J, 3) the published pose of animal 0, metres
    errors_m: np.ndarray  # (J,) NaN where the pose has no such landmark
    latency_ns: int | None  # pulse edge to pose received


@dataclass
class DemoScorer:
    """Scores poses of animal 0 at trigger index k against ``truth[k % len(truth)]`` (F, J, 3)."""

    truth: np.ndarray
    wall_minus_monotonic_ns: int = field(default_factory=lambda: time.time_ns() - time.monotonic_ns())
    edges_ns: dict[int, int] = field(default_factory=dict)  # trigger index -> edge, monotonic
    scores: dict[int, PoseScore] = field(default_factory=dict)
    received_ns: dict[int, int] = field(default_factory=dict)  # trigger index -> pose received, wall
    duplicates: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        truth = np.asarray(self.truth, dtype=np.float64)
        if truth.ndim != 3 or truth.shape[1:] != (len(MACAQUE.landmarks), 3) or len(truth) == 0:
            raise ValueError(f"ground truth must be (frames, {len(MACAQUE.landmarks)}, 3), got {truth.shape}")
        self.truth = truth

    def on_pulse(self, pulse) -> None:
        """A ``trigger.observe.Pulse`` from the wire (a new run restarts its indices)."""
        with self._lock:
            if pulse.index == 0:
                self.edges_ns.clear()
            self.edges_ns[pulse.index] = pulse.edge_time_ns

    def on_pose(self, pose: Pose) -> PoseScore | None:
        k = pose.trigger_index
        if not pose.animals:
            return None
        positions = pose.animal(pose.animals[0].id).positions
        errors = np.linalg.norm(positions - self.truth[k % len(self.truth)], axis=1)
        received = pose.received_ns or time.time_ns()
        with self._lock:
            edge = self.edges_ns.get(k)
            latency = None if edge is None else received - (edge + self.wall_minus_monotonic_ns)
            if k in self.scores:
                self.duplicates += 1
            score = PoseScore(k, positions, errors, latency)
            self.scores[k] = score
            self.received_ns[k] = received
        return score

    def edge_wall_ns(self, k: int) -> int | None:
        edge = self.edges_ns.get(k)
        return None if edge is None else edge + self.wall_minus_monotonic_ns

    def summary(self) -> dict:
        with self._lock:
            scores = list(self.scores.values())
        errors = np.array([s.errors_m for s in scores]) if scores else np.empty((0, len(MACAQUE.landmarks)))
        finite = errors[np.isfinite(errors)]
        per_landmark = {
            name: (round(float(np.nanmedian(errors[:, j])), 4) if np.isfinite(errors[:, j]).any() else None)
            for j, name in enumerate(MACAQUE.landmarks)
        }
        latencies = [s.latency_ns for s in scores if s.latency_ns is not None]
        return {
            "poses_published": len(scores),
            "median_error_m": round(float(np.median(finite)), 4) if finite.size else None,
            "p90_error_m": round(float(np.percentile(finite, 90)), 4) if finite.size else None,
            "per_landmark_median_error_m": per_landmark,
            "landmarks_missing": int(errors.size - finite.size),
            "latency_ms": percentiles_ms(latencies),
        }


# what each stage of a pose's latency is, from the pose server's timings lines
STAGES = (
    ("pulse_to_host_receive", "exposure, readout, transfer and grab on the camera host"),
    ("worker_tap", "the worker waiting for every view of the index (tap_ns)"),
    ("worker_crop", "crop planning and crops (crop_ns)"),
    ("worker_model", "the pose model (model_ns)"),
    ("detections_in_flight", "detections from worker to pose server (in_flight_ns)"),
    ("assemble", "the pose server waiting for every worker (assemble_ns)"),
    ("triangulate", "triangulation (triangulate_ns)"),
    ("refine", "the causal refiner (refine_ns)"),
    ("publish_to_subscriber", "pose stream to this subscriber"),
)


def latency_breakdown(timings_path: pathlib.Path, scorer: DemoScorer) -> dict[str, dict]:
    """p50 / p99 ms of every stage over the poses the scorer received."""
    stages: dict[str, list[int]] = {name: [] for name, _ in STAGES}
    try:
        lines = timings_path.read_text().splitlines()
    except FileNotFoundError:
        lines = []
    for line in lines:
        try:
            t = json.loads(line)
        except ValueError:  # a line cut short by the stop
            continue
        k = t.get("trigger_index")
        edge = scorer.edge_wall_ns(k)
        received = scorer.received_ns.get(k)
        if edge is not None:
            stages["pulse_to_host_receive"].append(t["receive_wall_ns"] - edge)
        for name, key in (("worker_tap", "tap_ns"), ("worker_crop", "crop_ns"), ("worker_model", "model_ns"),
                          ("detections_in_flight", "in_flight_ns"), ("assemble", "assemble_ns"),
                          ("triangulate", "triangulate_ns"), ("refine", "refine_ns")):
            if t.get(key) is not None:
                stages[name].append(t[key])
        if received is not None:
            stages["publish_to_subscriber"].append(received - t["publish_wall_ns"])
    return {name: {**percentiles_ms(stages[name]), "what": what} for name, what in STAGES}
