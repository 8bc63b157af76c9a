"""Pose for recorded sessions (``oms infer``): the detector and triangulator over a session
folder, chunked, sharded by trigger-index range, resumable; NPZ and anipose CSV outputs.

:func:`run` with a :class:`SessionFrames`, a :class:`Detector` (:class:`ModelDetector`),
an :class:`InferPlan` (:func:`plan`) and a :class:`Checkpoint`; :func:`merge_shards`
joins shard outputs. Formats: ``docs/infer.md``.
"""

from inference.offline.checkpoint import Checkpoint, checkpoint_folder
from inference.offline.detect import (
    AnimalEstimate,
    Detector,
    ModelDetector,
    ViewFrame,
    crop_window,
)
from inference.offline.merge import MergeError, merge_shards
from inference.offline.poses import (
    PosesFileError,
    PoseTable,
    anipose_columns,
    load_npz,
    save_npz,
    write_anipose_csv,
)
from inference.offline.run import InferPlan, InferSettings, infer_chunk, plan, run, run_identity
from inference.offline.session_frames import InferInputError, SessionFrames
from inference.offline.shards import DEFAULT_CHUNK_SIZE, Shard, chunks_of, parse_shard, shard_chunks

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "AnimalEstimate",
    "Checkpoint",
    "Detector",
    "InferInputError",
    "InferPlan",
    "InferSettings",
    "MergeError",
    "ModelDetector",
    "PoseTable",
    "PosesFileError",
    "SessionFrames",
    "Shard",
    "ViewFrame",
    "anipose_columns",
    "checkpoint_folder",
    "chunks_of",
    "crop_window",
    "infer_chunk",
    "load_npz",
    "merge_shards",
    "parse_shard",
    "plan",
    "run",
    "run_identity",
    "save_npz",
    "shard_chunks",
    "write_anipose_csv",
]
