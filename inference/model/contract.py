"""The pose-model ONNX contract, read from a model file without the ``onnx`` package.

A pose model is an ONNX graph with one input ``image`` float32 (N, 3, S, S) (N dynamic,
S static, a multiple of 8) and one output ``heatmaps`` float32 (N, 14, S/8, S/8): the
13 MACAQUE landmarks in order, then the background (channel 13). Its ``metadata_props``
say how a frame becomes the input (all keys required unless marked optional):

==================  =====================================================================
``oms_contract``    ``"1"``, the contract version
``landmarks``       JSON list of the 13 landmark names, in channel order
``pixel_order``     ``"RGB"`` or ``"BGR"``: the order of the 3 input channels
``mean``, ``std``   JSON lists of 3 floats: input = (pixel / 255 - mean) / std, per channel
``mono``            how a Mono8 frame becomes 3 channels: ``"replicate"``
``bayer``           how a BayerRG8 frame becomes 3 channels: ``"demosaic"`` (bilinear
                    demosaicing to RGB, then as an RGB frame)
``crop_scale``      optional, default 1.3: the crop's side over the animal's larger
                    extent (landmark bounding box) the model was trained on
``gflop_per_crop``, optional: cost, shown by ``oms model info``
``parameters``
==================  =====================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from inference.geometry.skeleton import MACAQUE

CONTRACT_VERSION = "1"
INPUT_NAME = "image"
OUTPUT_NAME = "heatmaps"
N_MAPS = MACAQUE.n_landmarks + 1
BACKGROUND_CHANNEL = MACAQUE.n_landmarks
STRIDE = 8
PIXEL_ORDERS = ("RGB", "BGR")
MONO_MODES = ("replicate",)
BAYER_MODES = ("demosaic",)
DEFAULT_CROP_SCALE = 1.3


class ModelContractError(ValueError):
    """A model that breaks the contract; the message names the field."""


@dataclass(frozen=True)
class ModelContract:
    """What a runtime needs to feed a model and read its output."""

    input_size: int
    pixel_order: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    mono: str
    bayer: str
    crop_scale: float
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def map_size(self) -> int:
        return self.input_size // STRIDE


def contract_metadata(
    *,
    mean: tuple[float, float, float],
    std: tuple[float, float, float],
    pixel_order: str = "RGB",
    crop_scale: float = DEFAULT_CROP_SCALE,
    extra: dict[str, str] | None = None,
) -> dict[str, str]:
    """The ``metadata_props`` of a conforming model (plus free-form ``extra`` keys)."""
    props = {
        "oms_contract": CONTRACT_VERSION,
        "landmarks": json.dumps(list(MACAQUE.landmarks)),
        "pixel_order": pixel_order,
        "mean": json.dumps([float(v) for v in mean]),
        "std": json.dumps([float(v) for v in std]),
        "mono": "replicate",
        "bayer": "demosaic",
        "crop_scale": repr(float(crop_scale)),
    }
    props.update(extra or {})
    return props


def _triple(metadata: dict[str, str], key: str, positive: bool) -> tuple[float, float, float]:
    try:
        values = json.loads(metadata[key])
        triple = tuple(float(v) for v in values)
    except (KeyError, TypeError, ValueError):
        raise ModelContractError(
            f"model metadata {key!r} must be a JSON list of 3 numbers, got {metadata.get(key)!r}"
        ) from None
    if len(triple) != 3 or (positive and min(triple) <= 0):
        what = "positive numbers" if positive else "numbers"
        raise ModelContractError(
            f"model metadata {key!r} must be a JSON list of 3 {what}, got {metadata[key]!r}"
        )
    return triple  # type: ignore[return-value]


def _choice(metadata: dict[str, str], key: str, allowed: tuple[str, ...]) -> str:
    value = metadata.get(key)
    if value not in allowed:
        raise ModelContractError(
            f"model metadata {key!r} must be one of {', '.join(allowed)}, got {value!r}"
        )
    return value


def check_contract(
    inputs: list[tuple[str, list, str]],
    outputs: list[tuple[str, list, str]],
    metadata: dict[str, str],
) -> ModelContract:
    """Check a graph's signature and metadata; ``inputs``/``outputs`` are
    (name, shape with str/None for dynamic axes, ONNX Runtime type string) per tensor."""
    if len(inputs) != 1 or inputs[0][0] != INPUT_NAME:
        names = [i[0] for i in inputs]
        raise ModelContractError(f"model inputs must be exactly [{INPUT_NAME!r}], got {names}")
    if len(outputs) < 1 or outputs[0][0] != OUTPUT_NAME:
        names = [o[0] for o in outputs]
        raise ModelContractError(f"model's first output must be {OUTPUT_NAME!r}, got {names}")
    _, shape, dtype = inputs[0]
    if dtype != "tensor(float)":
        raise ModelContractError(f"input {INPUT_NAME!r} must be float32, got {dtype}")
    if len(shape) != 4 or not all(isinstance(s, int) for s in shape[1:]):
        raise ModelContractError(
            f"input {INPUT_NAME!r} must be (N, 3, S, S) with static 3, S, S, got {shape}"
        )
    if isinstance(shape[0], int) and shape[0] != -1:
        raise ModelContractError(
            f"input {INPUT_NAME!r} must have a dynamic batch axis, got {shape[0]!r}"
        )
    _, channels, height, width = shape
    if channels != 3 or height != width or height % STRIDE or height < STRIDE:
        raise ModelContractError(
            f"input {INPUT_NAME!r} must be (N, 3, S, S) with S a multiple of {STRIDE}, got {shape}"
        )
    _, out_shape, out_dtype = outputs[0]
    if out_dtype != "tensor(float)":
        raise ModelContractError(f"output {OUTPUT_NAME!r} must be float32, got {out_dtype}")
    expected = [N_MAPS, height // STRIDE, width // STRIDE]
    if len(out_shape) != 4 or list(out_shape[1:]) != expected:
        raise ModelContractError(
            f"output {OUTPUT_NAME!r} must be (N, {N_MAPS}, {expected[1]}, {expected[2]}) "
            f"for a {height} px input, got {out_shape}"
        )
    version = metadata.get("oms_contract")
    if version != CONTRACT_VERSION:
        raise ModelContractError(
            f"model metadata 'oms_contract' must be {CONTRACT_VERSION!r}, got {version!r}"
        )
    try:
        landmarks = json.loads(metadata.get("landmarks", "null"))
    except ValueError:
        landmarks = metadata.get("landmarks")
    if landmarks != list(MACAQUE.landmarks):
        raise ModelContractError(
            f"model metadata 'landmarks' must be {list(MACAQUE.landmarks)}, got {landmarks!r}"
        )
    crop_scale_text = metadata.get("crop_scale", repr(DEFAULT_CROP_SCALE))
    try:
        crop_scale = float(crop_scale_text)
    except ValueError:
        crop_scale = float("nan")
    if not crop_scale >= 1.0:
        raise ModelContractError(
            f"model metadata 'crop_scale' must be a number >= 1, got {crop_scale_text!r}"
        )
    return ModelContract(
        input_size=int(height),
        pixel_order=_choice(metadata, "pixel_order", PIXEL_ORDERS),
        mean=_triple(metadata, "mean", positive=False),
        std=_triple(metadata, "std", positive=True),
        mono=_choice(metadata, "mono", MONO_MODES),
        bayer=_choice(metadata, "bayer", BAYER_MODES),
        crop_scale=crop_scale,
        metadata=dict(metadata),
    )
