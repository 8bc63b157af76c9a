"""The pose-model runtime: contract checks, preprocessing, crops and peak extraction (no torch)."""

from __future__ import annotations

import numpy as np
import pytest
from onnx import TensorProto

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio import StudioRenderer, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.geometry.studio_rig import studio_rig
from inference.model import (
    CropBox,
    ModelContractError,
    PoseModel,
    box_around,
    crop_frame,
    heatmap_peaks,
)
from inference.model.crops import crop_image
from inference.model.runtime import frame_to_rgb
from tests.model_onnx_helpers import bright_spot_model


def _write(tmp_path, data: bytes, name: str = "m.onnx"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _gaussian_maps(points_cells: np.ndarray, size: int, sigma: float = 1.0) -> np.ndarray:
    grid = np.arange(size, dtype=np.float64)
    gx = np.exp(-((grid - points_cells[..., 0:1]) ** 2) / (2 * sigma**2))
    gy = np.exp(-((grid - points_cells[..., 1:2]) ** 2) / (2 * sigma**2))
    maps = gy[..., :, None] * gx[..., None, :]
    return np.concatenate([maps, np.zeros((*maps.shape[:-3], 1, size, size))], axis=-3)


def test_heatmap_peaks_recover_sub_cell_positions_of_gaussian_peaks():
    rng = np.random.default_rng(0)
    cells = rng.uniform(1.0, 14.0, (5, 13, 2))
    points, confidence = heatmap_peaks(_gaussian_maps(cells, 16).astype(np.float32))
    expected = (cells + 0.5) * 8 - 0.5  # crop pixels of the map cells
    assert np.max(np.abs(points - expected)) < 0.01
    assert np.all((confidence > 0.75) & (confidence <= 1.0))


def test_heatmap_peaks_at_the_border_and_in_flat_maps_stay_on_the_cell():
    maps = np.zeros((1, 14, 4, 4), dtype=np.float32)
    maps[0, :13, 0, 3] = 0.5  # a corner peak: no neighbour on one side, no refinement
    points, confidence = heatmap_peaks(maps)
    np.testing.assert_allclose(points[0], np.tile([3.5 * 8 - 0.5, 0.5 * 8 - 0.5], (13, 1)))
    np.testing.assert_allclose(confidence, 0.5)
    flat, conf = heatmap_peaks(np.full((2, 14, 4, 4), -3.0, dtype=np.float32))
    assert np.all(np.isfinite(flat)) and np.all(conf == 0.0)


def test_heatmap_peaks_refuse_maps_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"^heatmaps must be \(N, >=13, H, W\), got \(14, 4, 4\)$"):
        heatmap_peaks(np.zeros((14, 4, 4)))


def test_crop_box_maps_frame_points_into_the_crop_and_back():
    box = CropBox(x0=100, y0=-20, side=80)
    points = np.array([[100.0, -20.0], [139.5, 19.5], [179.0, 59.0]])
    crop = box.to_crop(points, 32)
    np.testing.assert_allclose(crop[1], [15.5, 15.5])  # the box centre is the crop centre
    np.testing.assert_allclose(box.to_frame(crop, 32), points)


def test_crop_image_places_a_frame_pixel_where_to_crop_says_and_pads_black():
    frame = np.zeros((60, 80), dtype=np.uint8)
    frame[30:34, 40:44] = 255  # a 4 x 4 block centred on (41.5, 31.5)
    box = CropBox(x0=26, y0=16, side=32)  # 1:1 crop
    crop = crop_image(frame, box, 32)
    rows, cols = np.nonzero(crop)
    centre = box.to_crop(np.array([41.5, 31.5]), 32)
    np.testing.assert_allclose([cols.mean(), rows.mean()], centre)
    outside = crop_image(frame, CropBox(x0=-40, y0=-40, side=64), 16)
    assert outside.shape == (16, 16) and outside[:8, :8].max() == 0


def test_box_around_scales_the_larger_extent_and_refuses_no_points():
    box = box_around(np.array([[10.0, 10.0], [50.0, 30.0], [np.nan, np.nan]]), scale=1.5)
    assert box.side == 60 and (box.x0, box.y0) == (0, -10)
    with pytest.raises(ValueError, match=r"^a crop box needs at least one finite point$"):
        box_around(np.full((3, 2), np.nan))


def test_bayer_frames_are_demosaiced_as_the_renderer_mosaics_them():
    rig = scaled_rig(studio_rig(2), 8)
    scene = simulate_scene(2, seed=3)
    rgb = StudioRenderer(rig, pixel_format="RGB8", noise_sigma_dn=0).render(scene, 0, 0)
    bayer = StudioRenderer(rig, pixel_format="BayerRG8", noise_sigma_dn=0).render(scene, 0, 0)
    assert np.abs(frame_to_rgb(bayer, PixelFormat.BAYER_RG8).astype(int) - rgb).mean() < 3.0
    box = CropBox(x0=31, y0=17, side=64)  # odd corner: the crop must keep the filter phase
    crop = crop_frame(bayer, PixelFormat.BAYER_RG8, box, 32)
    assert np.abs(crop.astype(int) - crop_image(rgb, box, 32)).mean() < 3.0
    mono = crop_frame(rgb[..., 1], PixelFormat.MONO8, box, 32)
    assert np.array_equal(mono[..., 0], mono[..., 2])


def test_a_conforming_model_loads_and_predicts_in_frame_pixels(tmp_path):
    model = PoseModel.load(_write(tmp_path, bright_spot_model(32)))
    assert model.input_size == 32 and model.contract.map_size == 4
    frame = np.full((200, 300), 10, dtype=np.uint8)
    frame[120:128, 200:208] = 250  # bright 8 x 8 block, centre (203.5, 123.5)
    boxes = [CropBox(x0=180, y0=100, side=32), CropBox(x0=0, y0=0, side=32)]
    prediction = model.predict(frame, PixelFormat.MONO8, boxes)
    assert prediction.points.shape == (2, 13, 2) and prediction.confidence.shape == (2, 13)
    np.testing.assert_allclose(prediction.points[0], np.tile([203.5, 123.5], (13, 1)))
    assert np.all(prediction.confidence[0] == 1.0)  # 8 x 8 max-pool of bright pixels > 1
    empty = model.predict(frame, PixelFormat.MONO8, [])
    assert empty.points.shape == (0, 13, 2)


def test_preprocessing_honours_pixel_order_and_normalisation(tmp_path):
    rgb = PoseModel.load(_write(tmp_path, bright_spot_model(16), "rgb.onnx"))
    bgr = PoseModel.load(
        _write(
            tmp_path,
            bright_spot_model(16, metadata={"pixel_order": "BGR", "std": "[0.5, 0.5, 0.5]"}),
            "bgr.onnx",
        )
    )
    crop = np.zeros((1, 16, 16, 3), dtype=np.uint8)
    crop[..., 0] = 255  # pure red
    np.testing.assert_allclose(rgb.preprocess(crop)[0, :, 0, 0], [2.0, -2.0, -2.0], atol=1e-6)
    np.testing.assert_allclose(bgr.preprocess(crop)[0, :, 0, 0], [-1.0, -1.0, 1.0], atol=1e-6)
    with pytest.raises(
        ValueError, match=r"^crops must be \(N, 16, 16, 3\) uint8 RGB, got \(1, 8, 8, 3\) uint8$"
    ):
        rgb.preprocess(np.zeros((1, 8, 8, 3), dtype=np.uint8))


BROKEN = [
    (dict(input_name="input"), r"model inputs must be exactly \['image'\], got \['input'\]"),
    (dict(output_name="output"), r"model's first output must be 'heatmaps', got \['output'\]"),
    (dict(batch=1), r"input 'image' must have a dynamic batch axis, got 1"),
    (dict(input_type=TensorProto.DOUBLE), r"input 'image' must be float32, got tensor\(double\)"),
    (
        dict(out_channels=13),
        r"output 'heatmaps' must be \(N, 14, 4, 4\) for a 32 px input, got \[None, 13, 4, 4\]",
    ),
    (
        dict(pool=4),
        r"output 'heatmaps' must be \(N, 14, 4, 4\) for a 32 px input, got \[None, 14, 8, 8\]",
    ),
    (dict(drop=("oms_contract",)), r"model metadata 'oms_contract' must be '1', got None"),
    (
        dict(metadata={"landmarks": '["nose"]'}),
        r"model metadata 'landmarks' must be \[.*\], got \['nose'\]",
    ),
    (
        dict(metadata={"pixel_order": "RBG"}),
        r"model metadata 'pixel_order' must be one of RGB, BGR, got 'RBG'",
    ),
    (dict(drop=("mean",)), r"model metadata 'mean' must be a JSON list of 3 numbers, got None"),
    (
        dict(metadata={"std": "[0.25, 0, 0.25]"}),
        r"model metadata 'std' must be a JSON list of 3 positive numbers, got '\[0.25, 0, 0.25\]'",
    ),
    (
        dict(metadata={"mono": "green"}),
        r"model metadata 'mono' must be one of replicate, got 'green'",
    ),
    (
        dict(metadata={"bayer": "nearest"}),
        r"model metadata 'bayer' must be one of demosaic, got 'nearest'",
    ),
    (
        dict(metadata={"crop_scale": "0.5"}),
        r"model metadata 'crop_scale' must be a number >= 1, got '0.5'",
    ),
]


@pytest.mark.parametrize(("kwargs", "message"), BROKEN)
def test_a_model_that_breaks_the_contract_is_refused_naming_the_field(tmp_path, kwargs, message):
    path = _write(tmp_path, bright_spot_model(32, **kwargs))
    with pytest.raises(ModelContractError, match=f"^{path}: {message}$"):
        PoseModel.load(path)


def test_missing_and_unreadable_model_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match=f"^pose model {tmp_path / 'no.onnx'} does not exist$"):
        PoseModel.load(tmp_path / "no.onnx")
    junk = _write(tmp_path, b"not a model", "junk.onnx")
    with pytest.raises(ModelContractError, match=rf"^{junk}: not a loadable ONNX model \("):
        PoseModel.load(junk)
    with pytest.raises(ValueError, match=r"^threads must be an integer >= 1, got 0$"):
        PoseModel.load(junk, threads=0)


@pytest.mark.parametrize("box", [(100, 200, 300), (-50, -20, 200), (1200, 900, 256), (10, 10, 128), (10, 10, 64)])
def test_a_mono8_crop_equals_the_crop_of_the_whole_frame_made_rgb(box: tuple[int, int, int]) -> None:
    # crop_frame crops Mono8 before replicating its channel; the pixels must not change
    frame = np.random.default_rng(0).integers(0, 255, (1024, 1280), dtype=np.uint8)
    whole = crop_image(frame_to_rgb(frame, PixelFormat.MONO8), CropBox(*box), 128)
    assert np.array_equal(crop_frame(frame, PixelFormat.MONO8, CropBox(*box), 128), whole)
