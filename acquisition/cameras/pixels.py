"""The NumPy shape of a frame's pixels, as both GenICam backends hand them out.

8-bit mono and Bayer: (H, W) uint8; RGB8: (H, W, 3) uint8; the 12-bit packed formats
(Mono12p, BayerRG12p) stay packed, as the (H*W*3/2,) bytes the camera sent, so that
storing them costs no unpacking (two pixels in three bytes, SFNC "p" layout).
"""

from __future__ import annotations

import numpy as np

from acquisition.cameras.protocol import CameraSettings, PixelFormat

CHANNELS = {PixelFormat.MONO8: 1, PixelFormat.BAYER_RG8: 1, PixelFormat.RGB8: 3}
PACKED_12_BIT = frozenset({PixelFormat.MONO12P, PixelFormat.BAYER_RG12P})


def image_size_bytes(settings: CameraSettings) -> int:
    if settings.pixel_format in PACKED_12_BIT:
        return settings.width * settings.height * 3 // 2
    return settings.width * settings.height * CHANNELS[settings.pixel_format]


def pixel_view(memory: np.ndarray, settings: CameraSettings) -> np.ndarray:
    """A view (no copy) of the image at the start of a 1-D uint8 buffer.

    Raises ValueError when the buffer is shorter than the configured image.
    """
    size = image_size_bytes(settings)
    if memory.size < size:
        raise ValueError(
            f"buffer of {memory.size} bytes is shorter than a {settings.width}x{settings.height} "
            f"{settings.pixel_format.value} image ({size} bytes)"
        )
    image = memory[:size]
    if settings.pixel_format in PACKED_12_BIT:
        return image
    channels = CHANNELS[settings.pixel_format]
    if channels == 1:
        return image.reshape(settings.height, settings.width)
    return image.reshape(settings.height, settings.width, channels)
