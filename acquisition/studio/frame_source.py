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


class PrerenderedFrameSource:
    """Every frame of ``scene`` for some cameras, rendered once at construction.

    ``views`` maps the source's camera index (what a sim camera asks for: its serial's
    number less one) to the calibration camera of ``rig`` that sees it. Rendering costs
    ~0.1-1 s a view on a laptop core, far more than a frame period, so a simulated host
    renders its own cameras' views ahead and the real-time loop only hands out arrays.
    Exposure ``k`` shows scene frame ``k % scene.n_frames``, as ``RenderedFrameSource``.
    """

    def __init__(
        self,
        scene: Scene,
        rig: Rig,
        views: dict[int, str],
        pixel_format: PixelFormat | str = PixelFormat.MONO8,
    ) -> None:
        if not views:
            raise ValueError("prerendered frame source needs at least one view, got none")
        unknown = sorted(set(views.values()) - set(rig.names))
        if unknown:
            raise ValueError(
                f"prerendered frame source views name cameras not in the calibration: {unknown}"
            )
        renderer = RenderedFrameSource(scene, rig, pixel_format)
        self.pixel_format = renderer.pixel_format
        self.width, self.height = renderer.width, renderer.height
        self.n_frames = scene.n_frames
        names = list(rig.names)
        self._frames: dict[int, list[np.ndarray]] = {}
        for source_index, name in views.items():
            position = names.index(name)
            self._frames[source_index] = [renderer.frame(position, k) for k in range(scene.n_frames)]

    def frame(self, camera_index: int, exposure_index: int) -> np.ndarray:
        frames = self._frames.get(camera_index)
        if frames is None:
            raise ValueError(
                f"prerendered frame source has no view {camera_index!r}; it rendered {sorted(self._frames)}"
            )
        if isinstance(exposure_index, bool) or not isinstance(exposure_index, int | np.integer) or exposure_index < 0:
            raise ValueError(
                f"prerendered frame source exposure_index must be an integer >= 0, got {exposure_index!r}"
            )
        return frames[int(exposure_index) % self.n_frames]
