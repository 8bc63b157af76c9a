"""PatternSource: the checkable moving test pattern behind the simulated cameras' load mode."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.cameras.frame_source import (
    CAMERA_PATTERN_SHIFT,
    CHANNEL_PATTERN_SHIFT,
    FrameSource,
    PatternSource,
    frame_shape,
)
from acquisition.cameras.protocol import PixelFormat


def expected_mono(width: int, height: int, phase: int) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width]
    return ((x + y + phase) % 256).astype(np.uint8)


def test_conforms_to_the_frame_source_protocol() -> None:
    source = PatternSource(16, 8, PixelFormat.BAYER_RG8, n_cameras=2)
    assert isinstance(source, FrameSource)
    assert (source.width, source.height, source.pixel_format) == (16, 8, PixelFormat.BAYER_RG8)


def test_pixels_follow_the_formula_for_camera_and_exposure() -> None:
    source = PatternSource(300, 20, PixelFormat.MONO8, n_cameras=3)
    for camera_index, exposure_index in [(0, 0), (1, 5), (2, 300)]:
        frame = source.frame(camera_index, exposure_index)
        phase = exposure_index + CAMERA_PATTERN_SHIFT * camera_index
        np.testing.assert_array_equal(frame, expected_mono(300, 20, phase))
    np.testing.assert_array_equal(source.frame(1, 7), source.frame(1, 7 + 256))  # period 256


def test_frames_are_read_only_views_that_cost_no_copy() -> None:
    source = PatternSource(64, 32, PixelFormat.MONO8, n_cameras=2)
    a, b = source.frame(0, 1), source.frame(1, 2)
    assert np.shares_memory(a, b)
    assert not a.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        a[0, 0] = 1


def test_rgb_planes_are_shifted() -> None:
    source = PatternSource(8, 4, PixelFormat.RGB8)
    frame = source.frame(0, 3)
    assert frame.shape == frame_shape(8, 4, PixelFormat.RGB8) == (4, 8, 3)
    for channel in range(3):
        np.testing.assert_array_equal(
            frame[:, :, channel], expected_mono(8, 4, 3 + CHANNEL_PATTERN_SHIFT * channel)
        )


def test_verify_pattern_catches_wrong_exposure_camera_shape_and_one_bad_pixel() -> None:
    source = PatternSource(40, 30, PixelFormat.MONO8, n_cameras=2)
    good = source.frame(1, 9).copy()
    assert source.verify_pattern(good, 1, 9)
    assert not source.verify_pattern(good, 1, 10)
    assert not source.verify_pattern(good, 0, 9)
    assert not source.verify_pattern(good[:, :39], 1, 9)
    good[29, 39] ^= 1
    assert not source.verify_pattern(good, 1, 9)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(
        ValueError,
        match=r"^frame source pixel format must be one of Mono8, BayerRG8, RGB8, got 'Mono12p'$",
    ):
        PatternSource(8, 8, PixelFormat.MONO12P)
    with pytest.raises(
        ValueError, match=r"^pattern source width must be a positive integer, got 0$"
    ):
        PatternSource(0, 8)
    source = PatternSource(8, 8, n_cameras=2)
    with pytest.raises(
        ValueError, match=r"^pattern source camera_index must be within 0\.\.1, got 2$"
    ):
        source.frame(2, 0)
    with pytest.raises(ValueError, match=r"^pattern source exposure_index must be >= 0, got -1$"):
        source.frame(0, -1)
