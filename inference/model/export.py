"""Export a :class:`PoseMachine` to ONNX under the pose-model contract (``train`` extra)."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import torch

from inference.model.contract import INPUT_NAME, OUTPUT_NAME, contract_metadata
from inference.model.networks import LastStage, PoseMachine, count_cost

# Input normalisation of the models trained here: (pixel / 255 - 0.5) / 0.25.
MEAN = (0.5, 0.5, 0.5)
STD = (0.25, 0.25, 0.25)
OPSET = 17


def export_onnx(
    net: PoseMachine,
    path: Path,
    *,
    crop_scale: float,
    extra_metadata: dict[str, str] | None = None,
) -> bytes:
    """Write ``net``'s last stage as ``path`` (dynamic batch, metadata of the contract,
    checked with ``onnx.checker``); returns the file's bytes."""
    import onnx

    gflop, params = count_cost(net.config)
    size = net.config.input_size
    was_training = net.training
    net.eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript exporter is deprecated in favour of dynamo, which needs
        # onnxscript; it is still what writes a plain, dependency-free graph here.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            LastStage(net),
            (torch.zeros(1, 3, size, size),),
            buffer,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=OPSET,
            dynamo=False,
        )
    net.train(was_training)
    model = onnx.load_from_string(buffer.getvalue())
    props = contract_metadata(
        mean=MEAN,
        std=STD,
        crop_scale=crop_scale,
        extra={
            "model_name": net.config.name,
            "stages": str(net.config.n_stages),
            "gflop_per_crop": f"{gflop:.4f}",
            "parameters": str(params),
            **(extra_metadata or {}),
        },
    )
    del model.metadata_props[:]
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "openmonkeystudio"
    onnx.checker.check_model(model, full_check=True)
    data = model.SerializeToString()
    Path(path).write_bytes(data)
    return data


def torch_vs_onnxruntime(net: PoseMachine, path: Path, images: np.ndarray) -> float:
    """Max abs difference of the last stage's maps between torch and ONNX Runtime on
    ``images`` (N, 3, S, S) float32 model input."""
    from inference.model.runtime import PoseModel

    net.eval()
    with torch.no_grad():
        reference = net(torch.from_numpy(images))[-1].numpy()
    session = PoseModel.load(path).session
    got = session.run(None, {INPUT_NAME: images})[0]
    return float(np.max(np.abs(got - reference)))
