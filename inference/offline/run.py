"""One ``oms infer`` run: a shard's chunks of a session -> detections -> poses.

Per trigger index: the frames of every view; the detector's crops around the animal's
previous pose, or, at a chunk's first index and whenever tracking is lost, around the
point where the views' foreground (against the session's median background) meets, then
once more around the pose that gives (a coarse pass over whole frames where no
foreground is found); RANSAC triangulation with the MACAQUE left/right resolution. With ``refine``, each chunk is then refined as one
sequence (limb lengths and temporal smoothness, ``refine_sequence``). Chunks are read one
index ahead on an I/O thread, and each finished chunk goes to the checkpoint.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from dataclasses import asdict, dataclass
from types import SimpleNamespace

import numpy as np

from inference.geometry import MACAQUE, triangulate
from inference.geometry.triangulation import DEFAULT_MIN_INLIERS, DEFAULT_THRESHOLD_MRAD, MODES
from inference.offline.checkpoint import Checkpoint
from inference.offline.detect import Detector
from inference.offline.locate import DEFAULT_SAMPLES, SessionBackground
from inference.offline.poses import PoseTable, concatenate
from inference.offline.session_frames import SessionFrames
from inference.offline.shards import (
    DEFAULT_CHUNK_SIZE,
    WHOLE,
    Shard,
    check_chunk_size,
    chunks_of,
    shard_chunks,
)
from inference.workers.crop_plan import estimate_from_pose

LOCK_ON_PASSES = 2  # crops placed by the foreground (or a coarse pass), then by that pose


@dataclass(frozen=True)
class InferSettings:
    chunk_size: int = DEFAULT_CHUNK_SIZE
    refine: bool = False
    mode: str = "robust"
    threshold_mrad: float = DEFAULT_THRESHOLD_MRAD
    min_inliers: int = DEFAULT_MIN_INLIERS
    background_samples: int = DEFAULT_SAMPLES  # 0: no foreground locating, coarse passes only

    def __post_init__(self) -> None:
        check_chunk_size(self.chunk_size)
        if (
            isinstance(self.background_samples, bool)
            or not isinstance(self.background_samples, int)
            or self.background_samples < 0
        ):
            raise ValueError(
                f"background samples must be an integer >= 0, got {self.background_samples!r}"
            )
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")


@dataclass(frozen=True)
class InferPlan:
    """What a shard covers: the session's whole range and this shard's chunks."""

    first: int | None
    last: int | None
    shard: Shard
    chunks: tuple[tuple[int, int], ...]

    @property
    def n_indices(self) -> int:
        return sum(stop - start for start, stop in self.chunks)

    def info(self) -> dict:
        return {"session_first_index": self.first, "session_last_index": self.last, "shard": str(self.shard),
                "shard_first_index": self.chunks[0][0] if self.chunks else None,
                "shard_last_index": self.chunks[-1][1] - 1 if self.chunks else None}  # fmt: skip


def plan(
    frames: SessionFrames, shard: Shard = WHOLE, chunk_size: int = DEFAULT_CHUNK_SIZE
) -> InferPlan:
    bounds = frames.trigger_range()
    if bounds is None:
        return InferPlan(None, None, shard, ())
    chunks = shard_chunks(chunks_of(*bounds, chunk_size), shard)
    return InferPlan(bounds[0], bounds[1], shard, tuple(chunks))


def run_identity(
    frames: SessionFrames, plan_: InferPlan, settings: InferSettings, sources: dict
) -> dict:
    """What makes two runs' outputs the same: recorded in every output and checkpoint."""
    return {"session_id": frames.session_id, "cameras": frames.camera_names, "n_animals": 1,
            **sources, **asdict(settings), **plan_.info()}  # fmt: skip


def infer_chunk(frames: SessionFrames, detector: Detector, start: int, stop: int, settings: InferSettings,
                info: dict, locator: SessionBackground | None = None,
                on_index: Callable[[], None] = lambda: None) -> PoseTable:  # fmt: skip
    """Poses of trigger indices ``start..stop-1``, tracking started afresh at ``start``;
    ``on_index`` is called after each index (the progress bar)."""
    rig, n_views, n_landmarks = frames.rig, len(frames.rig), MACAQUE.n_landmarks
    n = stop - start
    points2d = np.full((n, n_views, n_landmarks, 2), np.nan)
    confidence2d = np.zeros((n, n_views, n_landmarks))
    points3d = np.full((n, n_landmarks, 3), np.nan)
    inliers = np.zeros((n, n_views, n_landmarks), bool)
    swapped = np.zeros((n, n_views, n_landmarks), bool)
    n_inliers = np.zeros((n, n_landmarks), np.int16)
    error = np.full((n, n_landmarks), np.nan)
    score = np.full((n, n_landmarks), np.nan)

    def fit(points, conf):
        return triangulate(points, rig, conf, skeleton=MACAQUE, mode=settings.mode,
                           threshold_mrad=settings.threshold_mrad, min_inliers=settings.min_inliers)  # fmt: skip

    def pose_of(views, estimate):
        """(points2d, confidence, result) of one index; ``estimate`` from the previous pose."""
        passes = 1
        if estimate is None:  # locking on: the foreground, else a coarse pass over whole frames
            passes = LOCK_ON_PASSES
            estimate = locator.locate(views) if locator is not None else None
            if estimate is None:
                points, conf = detector.detect(views, None)
                result = fit(points, conf)
                estimate = estimate_from_pose(result.points3d, k)
                if estimate is None:
                    return points, conf, result
        for _ in range(passes):
            points, conf = detector.detect(views, estimate)
            result = fit(points, conf)
            estimate = estimate_from_pose(result.points3d, k)
            if estimate is None:
                break
        return points, conf, result

    estimate = None
    with concurrent.futures.ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="oms-infer-read"
    ) as pool:
        ahead = pool.submit(frames.views, start)
        for i, k in enumerate(range(start, stop)):
            views = ahead.result()
            if k + 1 < stop:
                ahead = pool.submit(frames.views, k + 1)
            if not any(v is not None for v in views):
                estimate = None
                on_index()
                continue
            points, conf, result = pose_of(views, estimate)
            points2d[i], confidence2d[i] = points, conf
            points3d[i], inliers[i], swapped[i] = result.points3d, result.inliers, result.swapped
            n_inliers[i] = np.where(result.valid, result.n_inliers, 0)
            error[i] = result.reprojection_error_inliers
            fitted_conf = result.relabel(conf)
            with np.errstate(invalid="ignore"):
                score[i] = np.where(
                    result.valid,
                    np.min(np.where(result.inliers, fitted_conf, np.inf), axis=0),
                    np.nan,
                )
            estimate = estimate_from_pose(result.points3d, k)
            on_index()
    if settings.refine and np.isfinite(points3d).any():
        from inference.geometry import refine_sequence

        initial = SimpleNamespace(
            points3d=points3d, inliers=inliers, swapped=swapped, camera_names=tuple(rig.names)
        )
        refined = refine_sequence(points2d, rig, initial, confidence2d, skeleton=MACAQUE)
        points3d = refined.points3d
        n_inliers = np.where(np.isfinite(points3d).all(axis=-1), refined.n_views, 0).astype(
            np.int16
        )
        error = np.where(n_inliers > 0, refined.reprojection_error, np.nan)
        score = np.where(n_inliers > 0, score, np.nan)
    return PoseTable(
        np.arange(start, stop, dtype=np.int64), points3d[:, None], n_inliers[:, None], score[:, None],
        error[:, None], MACAQUE.landmarks, tuple(rig.names), info,
    )  # fmt: skip


def run(frames: SessionFrames, detector: Detector, plan_: InferPlan, settings: InferSettings,
        checkpoint: Checkpoint, on_indices: Callable[[int], None] = lambda n: None) -> PoseTable:  # fmt: skip
    """Every chunk of the plan (those in the checkpoint are read back, not recomputed)."""
    info = checkpoint.identity
    checkpoint.open()
    tables = []
    locator = None
    for start, stop in plan_.chunks:
        table = checkpoint.load(start)
        if table is None:
            if locator is None and settings.background_samples > 0:
                # Sampled over the session's whole range: the same for every shard.
                locator = SessionBackground.of_session(
                    frames, plan_.first, plan_.last, settings.background_samples
                )
            table = infer_chunk(
                frames, detector, start, stop, settings, info, locator, lambda: on_indices(1)
            )
            checkpoint.save(start, table)
        else:
            on_indices(stop - start)
        tables.append(table)
    if not tables:
        return PoseTable.empty(1, MACAQUE.landmarks, frames.camera_names, info)
    return concatenate(tables, info)
