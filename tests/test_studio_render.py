"""The studio renderer: formats, determinism, lens model, noise, and the frame source contract."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.cameras.frame_source import FrameSource, frame_shape
from acquisition.cameras.protocol import PixelFormat
from acquisition.studio.enclosure import Enclosure, WallFinish
from acquisition.studio.frame_source import RenderedFrameSource
from acquisition.studio.render import (
    StudioRenderer,
    parse_pixel_format,
    pixel_rays,
    scaled_camera,
    scaled_rig,
)
from acquisition.studio.scene import simulate_scene
from inference.geometry.studio_rig import studio_rig

FORMATS = ("Mono8", "BayerRG8", "RGB8")


@pytest.fixture(scope="module")
def scene():
    return simulate_scene(8, n_animals=2, seed=21)


@pytest.fixture(scope="module")
def small_rig():
    return scaled_rig(studio_rig(62).subset(["cam_5", "cam_40"]), 8)


@pytest.mark.parametrize("pixel_format", FORMATS)
def test_same_seed_renders_the_same_bytes(scene, small_rig, pixel_format: str) -> None:
    first = StudioRenderer(small_rig, scene.enclosure, pixel_format=pixel_format, noise_seed=3)
    second = StudioRenderer(small_rig, scene.enclosure, pixel_format=pixel_format, noise_seed=3)
    other = StudioRenderer(small_rig, scene.enclosure, pixel_format=pixel_format, noise_seed=4)
    for v in range(2):
        for f in (0, 7):
            image = first.render(scene, v, f)
            assert image.dtype == np.uint8
            assert image.shape == frame_shape(160, 128, PixelFormat(pixel_format))
            assert image.tobytes() == second.render(scene, v, f).tobytes()
            assert image.tobytes() != other.render(scene, v, f).tobytes()


def test_animals_are_drawn_over_the_background(scene, small_rig) -> None:
    renderer = StudioRenderer(small_rig, scene.enclosure, noise_sigma_dn=0.0)
    covered = [renderer.animal_mask(scene, v, 0) >= 0 for v in range(2)]
    assert any(c.any() for c in covered)
    background = [renderer.view(v).background for v in range(2)]
    for v in range(2):
        image = renderer.render(scene, v, 0)
        np.testing.assert_array_equal(image[~covered[v]], background[v][~covered[v]])
        if covered[v].any():
            assert np.any(image[covered[v]] != background[v][covered[v]])


def test_noise_is_zero_mean_with_the_asked_spread(small_rig) -> None:
    scene = simulate_scene(1, seed=0)
    clean = (
        StudioRenderer(small_rig, scene.enclosure, noise_sigma_dn=0.0)
        .render(scene, 0, 0)
        .astype(float)
    )
    noisy = (
        StudioRenderer(small_rig, scene.enclosure, noise_sigma_dn=3.0)
        .render(scene, 0, 0)
        .astype(float)
    )
    mid = (clean > 20) & (clean < 235)  # away from saturation
    difference = (noisy - clean)[mid]
    assert abs(difference.mean()) < 0.2 and difference.std() == pytest.approx(3.0, rel=0.1)


def test_bayer_mosaic_samples_the_rgb_image(scene, small_rig) -> None:
    rgb = StudioRenderer(
        small_rig, scene.enclosure, pixel_format="RGB8", noise_sigma_dn=0.0
    ).render(scene, 0, 3)
    bayer = StudioRenderer(
        small_rig, scene.enclosure, pixel_format="BayerRG8", noise_sigma_dn=0.0
    ).render(scene, 0, 3)
    # Animal pixels are rounded once from the same float shade, background pixels too.
    np.testing.assert_allclose(bayer[0::2, 0::2], rgb[0::2, 0::2, 0], atol=1)
    np.testing.assert_allclose(bayer[0::2, 1::2], rgb[0::2, 1::2, 1], atol=1)
    np.testing.assert_allclose(bayer[1::2, 0::2], rgb[1::2, 0::2, 1], atol=1)
    np.testing.assert_allclose(bayer[1::2, 1::2], rgb[1::2, 1::2, 2], atol=1)


def test_green_walls_are_green(small_rig) -> None:
    scene = simulate_scene(1, seed=0, enclosure=Enclosure(finish=WallFinish.GREEN))
    image = StudioRenderer(
        small_rig, scene.enclosure, pixel_format="RGB8", noise_sigma_dn=0.0
    ).render(scene, 0, 0)
    upper_half = (
        image[: image.shape[0] // 3].reshape(-1, 3).astype(int)
    )  # walls fill the top of a lower-ring view
    assert np.median(upper_half[:, 1] - upper_half[:, 0]) > 40


def test_pixel_rays_invert_the_lens_model() -> None:
    for fisheye in (False, True):
        camera = scaled_camera(studio_rig(2, fisheye=fisheye)[0], 8)
        xy = pixel_rays(camera)
        assert xy.shape == (128, 160, 2) and np.all(np.isfinite(xy))
        grid = np.stack(np.meshgrid(np.arange(160.0), np.arange(128.0)), axis=-1)
        np.testing.assert_allclose(camera.distort(xy.astype(np.float64)), grid, atol=1e-3)


def test_scaled_camera_keeps_pixel_centres() -> None:
    full = studio_rig(2)[0]
    small = scaled_camera(full, 4)
    point = full.center + np.array([0.6, 1.4, 0.3])
    np.testing.assert_allclose(
        small.project(point), (full.project(point) + 0.5) / 4 - 0.5, atol=1e-9
    )
    assert small.size == (320, 256)


@pytest.mark.parametrize(
    ("factor", "message"),
    [
        (0, "^downscale factor must be an integer >= 1, got 0$"),
        (3, "^downscale factor 3 does not divide the image size 1280x1024$"),
    ],
)
def test_scaled_camera_rejects_bad_factors(factor: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        scaled_camera(studio_rig(2)[0], factor)


@pytest.mark.parametrize("value", ["Mono16", PixelFormat.MONO12P])
def test_unsupported_pixel_format(value) -> None:
    with pytest.raises(
        ValueError, match=r"^pixel format must be one of Mono8, BayerRG8, RGB8, got "
    ):
        parse_pixel_format(value)


def test_rendered_frame_source_follows_the_frame_source_contract(scene, small_rig) -> None:
    source = RenderedFrameSource(scene, small_rig, PixelFormat.RGB8)
    assert isinstance(source, FrameSource)
    assert (source.width, source.height, source.pixel_format) == (160, 128, PixelFormat.RGB8)
    image = source.frame(1, 2)
    assert image.shape == frame_shape(160, 128, PixelFormat.RGB8) and not image.flags.writeable
    replay = source.frame(1, 2 + scene.n_frames)  # past the end the scene replays
    renderer = StudioRenderer(
        small_rig, scene.enclosure, pixel_format="RGB8", noise_seed=scene.seed
    )
    np.testing.assert_array_equal(image, renderer.render(scene, 1, 2))
    np.testing.assert_array_equal(replay, image)


@pytest.mark.parametrize(
    ("camera_index", "exposure_index", "message"),
    [
        (2, 0, "^rendered frame source camera_index must be within 0..1, got 2$"),
        (-1, 0, "^rendered frame source camera_index must be within 0..1, got -1$"),
        (0, -3, "^rendered frame source exposure_index must be an integer >= 0, got -3$"),
    ],
)
def test_rendered_frame_source_rejects_bad_indices(
    scene, small_rig, camera_index, exposure_index, message
) -> None:
    source = RenderedFrameSource(scene, small_rig)
    with pytest.raises(ValueError, match=message):
        source.frame(camera_index, exposure_index)


def test_rendered_frame_source_needs_one_image_size(scene) -> None:
    rig = studio_rig(2)
    mixed = type(rig)([rig[0], scaled_camera(rig[1], 2)])
    with pytest.raises(
        ValueError,
        match=r"^rendered frame source needs one image size for all cameras, got \[\(640, 512\), \(1280, 1024\)\]$",
    ):
        RenderedFrameSource(scene, mixed)


def test_renderer_refuses_a_scene_of_another_enclosure(small_rig) -> None:
    scene = simulate_scene(1, seed=0, enclosure=Enclosure(finish=WallFinish.GREEN))
    renderer = StudioRenderer(small_rig)
    with pytest.raises(
        ValueError, match=r"^the scene was made for another enclosure than the renderer draws: "
    ):
        renderer.render(scene, 0, 0)


def test_renderer_rejects_frames_outside_the_scene(scene, small_rig) -> None:
    renderer = StudioRenderer(small_rig, scene.enclosure)
    with pytest.raises(ValueError, match=r"^scene frame must be an integer within 0\.\.7, got 8$"):
        renderer.render(scene, 0, 8)
    with pytest.raises(ValueError, match=r"^camera_index must be within 0\.\.1, got 2$"):
        renderer.render(scene, 2, 0)
