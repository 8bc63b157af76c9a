"""Tiny ONNX pose models built with the ``onnx`` helper API (no torch), for contract tests.

The "bright spot" model: heatmaps = 8 x 8 max-pool of the normalised image, averaged over
the three channels, copied into all 14 maps; a crop's brightest 8 x 8 cell is therefore
every landmark's peak.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from inference.model.contract import contract_metadata


def bright_spot_model(
    size: int = 32,
    *,
    input_name: str = "image",
    output_name: str = "heatmaps",
    batch: int | str = "N",
    out_channels: int = 14,
    pool: int = 8,
    input_type: int = TensorProto.FLOAT,
    metadata: dict[str, str] | None = None,
    drop: tuple[str, ...] = (),
) -> bytes:
    cells = size // pool
    weight = np.full((out_channels, 3, 1, 1), 1.0 / 3.0, dtype=np.float32)
    nodes = []
    source = input_name
    if input_type != TensorProto.FLOAT:
        nodes.append(helper.make_node("Cast", [input_name], ["x"], to=TensorProto.FLOAT))
        source = "x"
    nodes += [
        helper.make_node(
            "MaxPool", [source], ["pooled"], kernel_shape=[pool, pool], strides=[pool, pool]
        ),
        helper.make_node("Conv", ["pooled", "w"], [output_name]),
    ]
    graph = helper.make_graph(
        nodes,
        "bright_spot",
        [helper.make_tensor_value_info(input_name, input_type, [batch, 3, size, size])],
        [
            helper.make_tensor_value_info(
                output_name, TensorProto.FLOAT, [batch, out_channels, cells, cells]
            )
        ],
        initializer=[numpy_helper.from_array(weight, "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    props = contract_metadata(mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25))
    props.update(metadata or {})
    for key in drop:
        props.pop(key)
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    return model.SerializeToString()
