"""Where a simulated camera's pixels come from: the ``FrameSource`` protocol.

A simulated camera asks its source for the image of one exposure of the scene: which
camera saw it and on which pulse (``exposure_index``, the index of the trigger pulse the
camera exposed on, or of the free-run exposure). The renderer of the synthetic studio
(``acquisition.studio.frame_source.RenderedFrameSource``) implements it; ``PatternSource``
here is the cheap one for load tests at full rate: a moving test pattern whose every
pixel can be checked, served as a view of a precomputed array so a frame costs nothing.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from acquisition.cameras.protocol import PixelFormat

# How many channels each 8-bit format has, i.e. the array shape a source returns:
# (height, width) for one channel, (height, width, 3) for RGB8.
CHANNELS_OF_FORMAT: dict[PixelFormat, int] = {
    PixelFormat.MONO8: 1,
    PixelFormat.BAYER_RG8: 1,
    PixelFormat.RGB8: 3,
}

PATTERN_PERIOD = 256  # the pattern repeats every 256 exposures (uint8 wrap)
CAMERA_PATTERN_SHIFT = 37  # pattern phase between neighbouring cameras, so views differ
CHANNEL_PATTERN_SHIFT = 85  # phase between the R, G and B planes of RGB8


def frame_shape(width: int, height: int, pixel_format: PixelFormat) -> tuple[int, ...]:
    """The NumPy shape of one frame: (H, W) for Mono8/BayerRG8, (H, W, 3) for RGB8."""
    channels = CHANNELS_OF_FORMAT.get(pixel_format)
    if channels is None:
        supported = ", ".join(fmt.value for fmt in CHANNELS_OF_FORMAT)
        raise ValueError(
            f"frame source pixel format must be one of {supported}, got {pixel_format.value!r}"
        )
    return (height, width) if channels == 1 else (height, width, channels)


@runtime_checkable
class FrameSource(Protocol):
    """Images of the scene, per camera and exposure.

    ``frame`` returns a read-only uint8 array of ``frame_shape(width, height,
    pixel_format)``. The camera hands it out without copying, and a caller may hold
    several frames at once, so the array must stay unchanged after it is returned: a
    fresh array per call, or a view of memory that is never written again. The same
    (camera_index, exposure_index) must give the same image (duplicated deliveries).
    """

    width: int
    height: int
    pixel_format: PixelFormat

    def frame(self, camera_index: int, exposure_index: int) -> np.ndarray: ...


class PatternSource:
    """A moving diagonal ramp: pixel(x, y) = (x + y + exposure + 37·camera [+ 85·channel]) mod 256.

    Like Aravis's fake camera, the pattern moves one grey level per exposure, so a
    frame served for the wrong exposure or camera, torn, or shifted fails
    ``verify_pattern``. All frames are windows of one precomputed array of width
    ``width + 256``: ``frame`` is an O(1) slice.
    """

    def __init__(
        self,
        width: int,
        height: int,
        pixel_format: PixelFormat = PixelFormat.MONO8,
        n_cameras: int = 1,
    ) -> None:
        for key, value in (("width", width), ("height", height), ("n_cameras", n_cameras)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"pattern source {key} must be a positive integer, got {value!r}")
        self.width = width
        self.height = height
        self.pixel_format = pixel_format
        self.n_cameras = n_cameras
        shape = frame_shape(width, height, pixel_format)
        ramp = np.add.outer(np.arange(height), np.arange(width + PATTERN_PERIOD))
        if len(shape) == 3:
            ramp = ramp[:, :, None] + CHANNEL_PATTERN_SHIFT * np.arange(shape[2])
        self._wide = (ramp % PATTERN_PERIOD).astype(np.uint8)
        self._wide.flags.writeable = False

    def _phase(self, camera_index: int, exposure_index: int) -> int:
        if not 0 <= camera_index < self.n_cameras:
            raise ValueError(
                f"pattern source camera_index must be within 0..{self.n_cameras - 1}, "
                f"got {camera_index!r}"
            )
        if exposure_index < 0:
            raise ValueError(f"pattern source exposure_index must be >= 0, got {exposure_index!r}")
        return (exposure_index + CAMERA_PATTERN_SHIFT * camera_index) % PATTERN_PERIOD

    def frame(self, camera_index: int, exposure_index: int) -> np.ndarray:
        """The (H, W) or (H, W, 3) read-only uint8 view for this camera and exposure."""
        start = self._phase(camera_index, exposure_index)
        return self._wide[:, start : start + self.width]

    def verify_pattern(self, pixels: np.ndarray, camera_index: int, exposure_index: int) -> bool:
        """True when ``pixels`` is exactly this camera's image of that exposure."""
        expected = self.frame(camera_index, exposure_index)
        return pixels.shape == expected.shape and bool(np.array_equal(pixels, expected))
