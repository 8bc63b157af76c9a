"""``RenderedFrameSource``: the simulated cameras' pixels, rendered from a scene.

Implements :class:`acquisition.cameras.frame_source.FrameSource`: ``frame(camera_index,
exposure_index)`` renders frame ``exposure_index`` of the scene as rig camera
``camera_index`` sees it. A scene has a finite length; exposures past its end replay
it from the start (exposure ``k`` shows scene frame ``k % n_frames``), so a simulated
camera can run for as long as a session lasts.
"""

from __future__ import annotations

import numpy as np

from acquisition.cameras.frame_source import frame_shape
from acquisition.cameras.protocol import PixelFormat
from acquisition.studio.render import StudioRenderer
from acquisition.studio.scene import Scene
from inference.geometry.rig import Rig


class RenderedFrameSource:
    """Rendered frames of ``scene`` through ``rig``; every camera must share one image size."""

    def __init__(
        self,
        scene: Scene,
        rig: Rig,
        pixel_format: PixelFormat | str = PixelFormat.MONO8,
        *,
        noise_seed: int | None = None,
        cache_cameras: int = 8,
    ) -> None:
        sizes = sorted({c.size for c in rig})
        if len(sizes) != 1:
            raise ValueError(
                f"rendered frame source needs one image size for all cameras, got {sizes}"
            )
        self.scene = scene
        self.rig = rig
        seed = scene.seed if noise_seed is None else noise_seed
        self._renderer = StudioRenderer(
            rig,
            scene.enclosure,
            pixel_format=pixel_format,
            noise_seed=seed,
            cache_cameras=cache_cameras,
        )
        self.pixel_format = self._renderer.pixel_format
        self.width, self.height = sizes[0]
        self.shape = frame_shape(self.width, self.height, self.pixel_format)

    def frame(self, camera_index: int, exposure_index: int) -> np.ndarray:
        """(H, W) or (H, W, 3) read-only uint8 image of that camera and exposure."""
        if (
            isinstance(camera_index, bool)
            or not isinstance(camera_index, int | np.integer)
            or not 0 <= camera_index < len(self.rig)
        ):
            raise ValueError(
                f"rendered frame source camera_index must be within 0..{len(self.rig) - 1}, got {camera_index!r}"
            )
        if (
            isinstance(exposure_index, bool)
            or not isinstance(exposure_index, int | np.integer)
            or exposure_index < 0
        ):
            raise ValueError(
                f"rendered frame source exposure_index must be an integer >= 0, got {exposure_index!r}"
            )
        image = self._renderer.render(
            self.scene, int(camera_index), int(exposure_index) % self.scene.n_frames
        )
        image.flags.writeable = False
        return image
