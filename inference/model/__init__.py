"""Pose models: the ONNX contract, the runtime the workers share, training and evaluation.

Runtime (ONNX Runtime only): :class:`PoseModel` (load + check a model, crop, predict),
:func:`crop_frame`, :func:`heatmap_peaks`, :class:`CropBox`. Training and export
(:mod:`inference.model.networks`, :mod:`.train`, :mod:`.export`) need the ``train`` extra.
"""

from pathlib import Path

from inference.model.contract import ModelContract, ModelContractError
from inference.model.crops import CropBox, box_around
from inference.model.runtime import PoseModel, Prediction, crop_frame, frame_to_rgb, heatmap_peaks

DEMO_MODEL_PATH = Path(__file__).with_name("demo") / "demo-pose-128.onnx"

__all__ = [
    "DEMO_MODEL_PATH",
    "CropBox",
    "ModelContract",
    "ModelContractError",
    "PoseModel",
    "Prediction",
    "box_around",
    "crop_frame",
    "frame_to_rgb",
    "heatmap_peaks",
]
