"""Run a pose model: load and check it, turn frames into its input, read landmarks back.

The one code path of the live workers and of ``oms model evaluate``::

    model = PoseModel.load("model.onnx", threads=1)
    box = model.box_around(points2d_guess)             # a CropBox in frame pixels
    crop = crop_frame(frame, PixelFormat.MONO8, box, model.input_size)
    points, confidence = model.predict_crops(crop[None])   # crop pixels
    points_frame = box.to_frame(points[0], model.input_size)

or ``model.predict(frame, pixel_format, boxes)`` for all of that at once. Only ONNX
Runtime and NumPy/OpenCV are needed (no torch, no ``onnx`` package).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from acquisition.cameras.protocol import PixelFormat
from inference.geometry.skeleton import MACAQUE
from inference.model.contract import (
    BACKGROUND_CHANNEL,
    INPUT_NAME,
    STRIDE,
    ModelContract,
    ModelContractError,
    check_contract,
)
from inference.model.crops import CropBox, box_around, crop_image

FRAME_FORMATS = (PixelFormat.MONO8, PixelFormat.BAYER_RG8, PixelFormat.RGB8)
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def frame_to_rgb(frame: np.ndarray, pixel_format: PixelFormat) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit frame, as the contract's ``mono``/``bayer`` say:
    Mono8 replicated into three channels, BayerRG8 demosaiced bilinearly."""
    if pixel_format is PixelFormat.RGB8:
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"an RGB8 frame must be (H, W, 3), got {frame.shape}")
        return frame
    if frame.ndim != 2:
        raise ValueError(f"a {pixel_format.value} frame must be (H, W), got {frame.shape}")
    if pixel_format is PixelFormat.MONO8:
        return np.repeat(frame[..., None], 3, axis=-1)
    if pixel_format is PixelFormat.BAYER_RG8:
        # GenICam's BayerRG (R at row 0, column 0) is what OpenCV calls BG.
        return cv2.cvtColor(frame, cv2.COLOR_BayerBG2RGB)
    raise ValueError(
        f"pixel format must be one of {', '.join(f.value for f in FRAME_FORMATS)}, got {pixel_format!r}"
    )


def crop_frame(frame: np.ndarray, pixel_format: PixelFormat, box: CropBox, size: int) -> np.ndarray:
    """(size, size, 3) uint8 RGB crop of ``box`` from a frame in ``pixel_format``.

    A Bayer frame is demosaiced only over the box (widened to even coordinates so that
    the colour filter phase is kept), and a Mono8 frame is cropped before its channel is
    replicated: neither costs a whole-frame conversion per crop.
    """
    if pixel_format is PixelFormat.BAYER_RG8:
        height, width = frame.shape[:2]
        ix0 = max(box.x0, 0) & ~1
        iy0 = max(box.y0, 0) & ~1
        ix1 = min(box.x0 + box.side + 2, width)
        iy1 = min(box.y0 + box.side + 2, height)
        if ix1 - ix0 < 2 or iy1 - iy0 < 2:
            return np.zeros((size, size, 3), dtype=np.uint8)
        rgb = frame_to_rgb(np.ascontiguousarray(frame[iy0:iy1, ix0:ix1]), pixel_format)
        return crop_image(rgb, CropBox(box.x0 - ix0, box.y0 - iy0, box.side), size)
    if pixel_format is PixelFormat.MONO8:
        if frame.ndim != 2:
            raise ValueError(f"a Mono8 frame must be (H, W), got {frame.shape}")
        # crop (and resize) one channel, then replicate: never copy the whole frame 3 times
        return frame_to_rgb(crop_image(frame, box, size), pixel_format)
    return crop_image(frame_to_rgb(frame, pixel_format), box, size)


def heatmap_peaks(heatmaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Landmarks from belief maps (N, C, H, W) (C >= 13; a background channel is ignored).

    Returns (points (N, 13, 2) in crop pixels of the model input, confidence (N, 13)):
    each landmark's maximum, refined to sub-cell precision by fitting a parabola to
    the log of the map through the maximum and its two neighbours along each axis
    (exact for a Gaussian peak), the shift clipped to half a cell; the confidence is
    the map's value at the maximum, clipped to 0..1.
    """
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    if heatmaps.ndim != 4 or heatmaps.shape[1] < MACAQUE.n_landmarks:
        raise ValueError(f"heatmaps must be (N, >=13, H, W), got {heatmaps.shape}")
    maps = heatmaps[:, : MACAQUE.n_landmarks]
    n, j, h, w = maps.shape
    flat = maps.reshape(n, j, h * w)
    best = np.argmax(flat, axis=-1)
    peak = np.take_along_axis(flat, best[..., None], axis=-1)[..., 0]
    row, col = np.divmod(best, w)
    n_idx, j_idx = np.meshgrid(np.arange(n), np.arange(j), indexing="ij")

    def offset(values_at, at, limit):
        lo, hi = np.maximum(at - 1, 0), np.minimum(at + 1, limit - 1)
        left, centre, right = (np.log(np.maximum(values_at(i), 1e-6)) for i in (lo, at, hi))
        curvature = left - 2 * centre + right
        with np.errstate(divide="ignore", invalid="ignore"):
            shift = np.where(curvature < -1e-9, 0.5 * (left - right) / curvature, 0.0)
        inner = (at > 0) & (at < limit - 1)
        return np.where(inner, np.clip(shift, -0.5, 0.5), 0.0)

    dx = offset(lambda c: maps[n_idx, j_idx, row, c], col, w)
    dy = offset(lambda r: maps[n_idx, j_idx, r, col], row, h)
    cells = np.stack([col + dx, row + dy], axis=-1)
    points = (cells + 0.5) * STRIDE - 0.5
    return points.astype(np.float64), np.clip(peak, 0.0, 1.0).astype(np.float64)


@dataclass(frozen=True)
class Prediction:
    """Landmarks of one crop per box: ``points`` (N, 13, 2) frame pixels, ``confidence`` (N, 13)."""

    points: np.ndarray
    confidence: np.ndarray


class PoseModel:
    """An ONNX pose model checked against the contract, run by ONNX Runtime."""

    def __init__(self, session, contract: ModelContract, path: Path | None = None) -> None:
        self.session = session
        self.contract = contract
        self.path = path
        c = contract
        order = [0, 1, 2] if c.pixel_order == "RGB" else [2, 1, 0]
        self._order = np.array(order)
        self._scale = (1.0 / (255.0 * np.asarray(c.std, dtype=np.float32)))[order]
        self._shift = (np.asarray(c.mean, dtype=np.float32) / np.asarray(c.std, np.float32))[order]

    @classmethod
    def load(
        cls, path: Path | str, *, threads: int = 1, providers: Sequence[str] | None = None
    ) -> PoseModel:
        """Open ``path`` with ``threads`` intra-op threads; ModelContractError if it breaks the contract."""
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ValueError(f"pose model {path} does not exist")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            session = ort.InferenceSession(
                str(path), options, providers=list(providers or ["CPUExecutionProvider"])
            )
        except Exception as exc:  # ORT raises its own exception types for unreadable files
            raise ModelContractError(f"{path}: not a loadable ONNX model ({exc})") from None
        return cls(session, read_contract(session, path), path)

    @property
    def input_size(self) -> int:
        return self.contract.input_size

    def box_around(self, points2d: np.ndarray) -> CropBox:
        """The crop box for an animal whose landmarks are (about) ``points2d`` (N, 2)."""
        return box_around(points2d, self.contract.crop_scale)

    def preprocess(self, crops: np.ndarray) -> np.ndarray:
        """(N, S, S, 3) uint8 RGB crops -> (N, 3, S, S) float32 model input."""
        crops = np.asarray(crops)
        s = self.input_size
        if crops.ndim != 4 or crops.shape[1:] != (s, s, 3) or crops.dtype != np.uint8:
            raise ValueError(
                f"crops must be (N, {s}, {s}, 3) uint8 RGB, got {crops.shape} {crops.dtype}"
            )
        x = crops[..., self._order].astype(np.float32) * self._scale - self._shift
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2))

    def heatmaps(self, crops: np.ndarray) -> np.ndarray:
        """(N, 14, S/8, S/8) belief maps of (N, S, S, 3) uint8 RGB crops."""
        return self.session.run(None, {INPUT_NAME: self.preprocess(crops)})[0]

    def predict_crops(self, crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 13, 2) crop pixels, confidence (N, 13)) of (N, S, S, 3) RGB crops."""
        return heatmap_peaks(self.heatmaps(crops))

    def predict(
        self, frame: np.ndarray, pixel_format: PixelFormat, boxes: Sequence[CropBox]
    ) -> Prediction:
        """Landmarks in frame pixels of one crop per box of ``frame``, run as one batch."""
        s = self.input_size
        if not boxes:
            empty = np.zeros((0, MACAQUE.n_landmarks))
            return Prediction(np.zeros((0, MACAQUE.n_landmarks, 2)), empty)
        crops = np.stack([crop_frame(frame, pixel_format, b, s) for b in boxes])
        points, confidence = self.predict_crops(crops)
        frame_points = np.stack([b.to_frame(p, s) for b, p in zip(boxes, points, strict=True)])
        return Prediction(frame_points, confidence)


def read_contract(session, path: Path | str = "model") -> ModelContract:
    """The contract of an ONNX Runtime session's model; ModelContractError naming the field."""

    def signature(args):
        return [
            (a.name, [d if isinstance(d, int) else None for d in a.shape], a.type) for a in args
        ]

    metadata = dict(session.get_modelmeta().custom_metadata_map)
    try:
        return check_contract(
            signature(session.get_inputs()), signature(session.get_outputs()), metadata
        )
    except ModelContractError as exc:
        raise ModelContractError(f"{path}: {exc}") from None


__all__ = [
    "BACKGROUND_CHANNEL",
    "PoseModel",
    "Prediction",
    "crop_frame",
    "frame_to_rgb",
    "heatmap_peaks",
    "read_contract",
]
