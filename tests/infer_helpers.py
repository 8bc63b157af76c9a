"""Helpers of the ``oms infer`` tests: a small recorded session of the simulated studio and
tiny ONNX pose models (one that keeps the contract, ones that break it)."""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

from acquisition.studio.recorded_session import record_simulated_session
from acquisition.studio.render import scaled_rig
from acquisition.studio.scene import Scene, simulate_scene
from inference.geometry import Rig, studio_rig
from inference.model.contract import N_MAPS, contract_metadata

N_CAMERAS = 8
N_FRAMES = 12
DOWNSCALE = 8  # 160 x 128 frames
GAP = ("cam_2", 5)  # one missed pulse in the session, as the field has them


@dataclass(frozen=True)
class RecordedSession:
    folder: pathlib.Path
    calibration: pathlib.Path
    rig: Rig
    scene: Scene


def record_session(root: pathlib.Path, *, seed: int = 3, downscale: int = DOWNSCALE,
                   n_frames: int = N_FRAMES) -> RecordedSession:  # fmt: skip
    rig = scaled_rig(studio_rig(N_CAMERAS), downscale)
    scene = simulate_scene(n_frames, seed=seed)
    folder = record_simulated_session(root / "session", scene, rig, gaps={GAP})
    calibration = root / "calibration.toml"
    rig.save(calibration)
    return RecordedSession(folder, calibration, rig, scene)


def tiny_model(path: pathlib.Path, *, size: int = 32, output_name: str = "heatmaps", seed: int = 0,
               metadata: dict[str, str] | None = None) -> pathlib.Path:  # fmt: skip
    """A conforming (by default) pose model: 8x8 average pooling, a 1x1 convolution to 14
    maps, a sigmoid. Its peaks depend on the pixels, it knows nothing of macaques."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    weights = np.random.default_rng(seed).normal(0, 1, (N_MAPS, 3, 1, 1)).astype(np.float32)
    graph = helper.make_graph(
        [
            helper.make_node(
                "AveragePool", ["image"], ["pooled"], kernel_shape=[8, 8], strides=[8, 8]
            ),
            helper.make_node("Conv", ["pooled", "w"], ["logits"]),
            helper.make_node("Sigmoid", ["logits"], [output_name]),
        ],
        "tiny_pose",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, size, size])],
        [
            helper.make_tensor_value_info(
                output_name, TensorProto.FLOAT, ["N", N_MAPS, size // 8, size // 8]
            )
        ],
        [numpy_helper.from_array(weights, "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    props = (
        contract_metadata(mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25))
        if metadata is None
        else metadata
    )
    helper.set_model_props(model, props)
    onnx.save(model, str(path))
    return path


class GroundTruthDetector:
    """A detector that "sees" the scene's true landmarks in every view that has a frame."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.calls = 0

    def detect(self, views, estimate):
        self.calls += 1
        points = np.full((len(views), 13, 2), np.nan)
        for v, view in enumerate(views):
            if view is not None:
                points[v] = view.camera.project(self.scene.points3d[view.trigger_index, 0])
        return points, np.where(np.isfinite(points[..., 0]), 0.9, 0.0)
