"""Render the simulated studio as one camera sees it.

Per camera, once: the undistorted normalised coordinates of every pixel (from
``Camera.undistort``, which gives the pinhole or fisheye distortion exactly), the
background image and depth (:mod:`acquisition.studio.background`). Per frame: each body
capsule is ray-cast only inside its own projected bounding box, into a depth buffer
seeded with the background depth (the nearest hit wins, so body parts, animals and
barrels occlude one another), shaded by its normal (Lambert + ambient) in one fur
colour, pasted over the background, and sensor noise is added from a precomputed bank
at an offset drawn per (camera, frame), so the same seed gives the same bytes.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio.background import render_background
from acquisition.studio.enclosure import Enclosure
from acquisition.studio.raycast import camera_capsule_depth, capsule_normal
from acquisition.studio.scene import Scene
from acquisition.studio.silhouette import capsule_pixel_boxes
from inference.geometry.camera import Camera
from inference.geometry.rig import Rig

logger = logging.getLogger(__name__)

SUPPORTED_FORMATS = (PixelFormat.MONO8, PixelFormat.BAYER_RG8, PixelFormat.RGB8)
FUR_RGB = np.array([150.0, 118.0, 88.0], dtype=np.float32)
LIGHT_DIRECTION_WORLD = np.array([0.25, -0.15, 1.0]) / np.linalg.norm([0.25, -0.15, 1.0])
AMBIENT, DIFFUSE, BOUNCE = 0.4, 0.6, 0.15  # key light from above, fill from the floor
NOISE_SIGMA_DN = 2.0
NOISE_BANK_PAD = 1 << 16  # offsets into the bank; the pattern never lines up frame to frame
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)
# BayerRG: R at (even row, even column), B at (odd, odd), G elsewhere.
_BAYER_CHANNEL = np.array([[0, 1], [1, 2]], dtype=np.intp)


@dataclass(frozen=True)
class Appearance:
    """What a training-data generator varies so that a pose model does not learn one look.

    ``fur_rgb`` the fur albedo (0..255 per channel); ``wall_rgb`` the wall colour (None:
    the enclosure's finish); ``light_direction`` the key light's direction in the world
    (towards the light, normalised here); ``ambient`` / ``diffuse`` the fur's shading
    terms. The default is the studio's standard look.
    """

    fur_rgb: tuple[float, float, float] = tuple(float(v) for v in FUR_RGB)
    wall_rgb: tuple[float, float, float] | None = None
    light_direction: tuple[float, float, float] = tuple(float(v) for v in LIGHT_DIRECTION_WORLD)
    ambient: float = AMBIENT
    diffuse: float = DIFFUSE

    def __post_init__(self) -> None:
        for name in ("fur_rgb", "wall_rgb"):
            value = getattr(self, name)
            if value is None and name == "wall_rgb":
                continue
            rgb = np.asarray(value, dtype=np.float64)
            if rgb.shape != (3,) or not np.all((rgb >= 0) & (rgb <= 255)):
                raise ValueError(f"{name} must be three values within 0..255, got {value!r}")
        direction = np.asarray(self.light_direction, dtype=np.float64)
        if direction.shape != (3,) or not np.linalg.norm(direction) > 1e-9:
            raise ValueError(
                f"light_direction must be a non-zero 3-vector, got {self.light_direction!r}"
            )
        for name in ("ambient", "diffuse"):
            if not 0.0 <= getattr(self, name) <= 2.0:
                raise ValueError(f"{name} must be within 0..2, got {getattr(self, name)!r}")

    @property
    def light_unit(self) -> np.ndarray:
        direction = np.asarray(self.light_direction, dtype=np.float64)
        return direction / np.linalg.norm(direction)


def parse_pixel_format(value: PixelFormat | str) -> PixelFormat:
    """A supported 8-bit format from an enum or its GenICam name."""
    names = ", ".join(f.value for f in SUPPORTED_FORMATS)
    if isinstance(value, str):
        matches = [f for f in SUPPORTED_FORMATS if f.value == value]
        if not matches:
            raise ValueError(f"pixel format must be one of {names}, got {value!r}")
        return matches[0]
    if value not in SUPPORTED_FORMATS:
        raise ValueError(f"pixel format must be one of {names}, got {value!r}")
    return value


def scaled_camera(camera: Camera, factor: int) -> Camera:
    """The camera with its image shrunk ``factor`` times (pixel centres kept consistent)."""
    if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
        raise ValueError(f"downscale factor must be an integer >= 1, got {factor!r}")
    if factor == 1:
        return camera
    width, height = camera.size
    if width % factor or height % factor:
        raise ValueError(
            f"downscale factor {factor} does not divide the image size {width}x{height}"
        )
    matrix = camera.matrix.copy()
    matrix[:2, :2] /= factor
    matrix[:2, 2] = (matrix[:2, 2] + 0.5) / factor - 0.5
    return Camera(
        camera.name,
        (width // factor, height // factor),
        matrix,
        camera.distortion,
        camera.rvec,
        camera.tvec,
        camera.fisheye,
    )


def scaled_rig(rig: Rig, factor: int) -> Rig:
    return Rig(scaled_camera(c, factor) for c in rig)


def pixel_rays(camera: Camera) -> np.ndarray:
    """(H, W, 2) float32 undistorted normalised coordinates of every pixel centre.

    NaN where the lens model cannot map the pixel back (outside a fisheye's circle).
    """
    width, height = camera.size
    grid = np.stack(
        np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)),
        axis=-1,
    )
    xy = camera.undistort(grid)
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(camera.distort(xy) - grid, axis=-1)
    xy[~(err < 0.05)] = np.nan  # not a fixed point: the ray is outside the model's range
    return xy.astype(np.float32)


@dataclass(frozen=True)
class _Raster:
    """Pixels covered by animals: coordinates, shading factor and animal index."""

    rows: np.ndarray
    cols: np.ndarray
    shade: np.ndarray
    owner: np.ndarray


@dataclass
class _View:
    """What one camera keeps between frames."""

    camera: Camera
    x: np.ndarray  # (H, W) float32 undistorted normalised x of each pixel (NaN: no ray)
    y: np.ndarray  # (H, W) float32 likewise y
    background: np.ndarray  # (H, W) or (H, W, 3) uint8, in the output format
    depth: np.ndarray  # (H, W) float32 camera z of the background
    light: np.ndarray  # (3,) light direction in camera coordinates
    albedo: np.ndarray  # (C,) fur value per output channel, or (2, 2) Bayer tile


class StudioRenderer:
    """Frames of a scene in one 8-bit pixel format; per-camera caches kept for
    ``cache_cameras`` cameras (a full-size view holds ~17 MB)."""

    def __init__(
        self,
        rig: Rig,
        enclosure: Enclosure | None = None,
        *,
        pixel_format: PixelFormat | str = PixelFormat.MONO8,
        noise_seed: int = 0,
        noise_sigma_dn: float = NOISE_SIGMA_DN,
        cache_cameras: int = 8,
        appearance: Appearance | None = None,
    ) -> None:
        self.rig = rig
        self.appearance = Appearance() if appearance is None else appearance
        self.enclosure = Enclosure() if enclosure is None else enclosure
        self.pixel_format = parse_pixel_format(pixel_format)
        self.channels = 3 if self.pixel_format is PixelFormat.RGB8 else 1
        self.noise_seed = int(noise_seed)
        self._views: OrderedDict[int, _View] = OrderedDict()
        self._rays: dict[tuple, np.ndarray] = {}  # pixel rays depend on intrinsics only
        self._cache_cameras = max(1, int(cache_cameras))
        sizes = {c.size for c in rig}
        largest = max(w * h for w, h in sizes)
        bank = np.random.default_rng([self.noise_seed, 0x5E45]).normal(
            0.0, noise_sigma_dn, largest * self.channels + NOISE_BANK_PAD
        )
        bank = np.rint(bank)
        self._noise_up = np.clip(bank, 0, 255).astype(np.uint8)
        self._noise_down = np.clip(-bank, 0, 255).astype(np.uint8)

    # -- per camera ---------------------------------------------------------------------

    def _to_format(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) float RGB -> uint8 image in the output format."""
        if self.pixel_format is PixelFormat.RGB8:
            out = rgb
        elif self.pixel_format is PixelFormat.MONO8:
            out = rgb @ LUMA
        else:
            h, w = rgb.shape[:2]
            channel = _BAYER_CHANNEL[np.arange(h)[:, None] % 2, np.arange(w)[None, :] % 2]
            out = np.take_along_axis(rgb, channel[..., None], axis=-1)[..., 0]
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)

    def view(self, camera_index: int) -> _View:
        if not 0 <= camera_index < len(self.rig):
            raise ValueError(
                f"camera_index must be within 0..{len(self.rig) - 1}, got {camera_index!r}"
            )
        cached = self._views.get(camera_index)
        if cached is not None:
            self._views.move_to_end(camera_index)
            return cached
        camera = self.rig[camera_index]
        logger.debug("precomputing rays and background of %s", camera.name)
        key = (camera.size, camera.matrix.tobytes(), camera.distortion.tobytes(), camera.fisheye)
        xy = self._rays.get(key)
        if xy is None:
            xy = self._rays[key] = pixel_rays(camera)
        rays_cam = np.concatenate([xy.astype(np.float64), np.ones((*xy.shape[:2], 1))], axis=-1)
        look = self.appearance
        rgb, depth = render_background(
            camera.center, rays_cam @ camera.rotation, self.enclosure, wall_rgb=look.wall_rgb
        )
        fur = np.asarray(look.fur_rgb, dtype=np.float32)
        if self.pixel_format is PixelFormat.RGB8:
            albedo = fur
        elif self.pixel_format is PixelFormat.MONO8:
            albedo = np.array([fur @ LUMA], dtype=np.float32)
        else:
            albedo = fur[_BAYER_CHANNEL]
        view = _View(
            camera=camera,
            x=np.ascontiguousarray(xy[..., 0]),
            y=np.ascontiguousarray(xy[..., 1]),
            background=self._to_format(rgb),
            depth=depth,
            light=camera.rotation @ look.light_unit,
            albedo=albedo,
        )
        self._views[camera_index] = view
        while len(self._views) > self._cache_cameras:
            self._views.popitem(last=False)
        return view

    # -- per frame ----------------------------------------------------------------------

    def render(self, scene: Scene, camera_index: int, frame: int) -> np.ndarray:
        """(H, W) or (H, W, 3) uint8 image of ``frame`` from camera ``camera_index``."""
        view = self.view(camera_index)
        image = view.background.copy()
        raster = self._raster(view, scene, frame)
        if raster is not None:
            self._paint(view, image, raster)
        return self._add_noise(image, camera_index, frame)

    def animal_mask(self, scene: Scene, camera_index: int, frame: int) -> np.ndarray:
        """(H, W) int8: the index of the animal seen at each pixel, -1 for background."""
        view = self.view(camera_index)
        width, height = view.camera.size
        mask = np.full((height, width), -1, dtype=np.int8)
        raster = self._raster(view, scene, frame)
        if raster is not None:
            mask[raster.rows, raster.cols] = raster.owner
        return mask

    def _raster(self, view: _View, scene: Scene, frame: int) -> _Raster | None:
        """Ray-cast the scene's capsules into a depth buffer over their joint bounding box."""
        if scene.enclosure != self.enclosure:
            raise ValueError(
                "the scene was made for another enclosure than the renderer draws: "
                f"{scene.enclosure} vs {self.enclosure}"
            )
        caps = scene.capsules(frame)
        rot, trans = view.camera.rotation, view.camera.tvec
        a = caps.a @ rot.T + trans
        b = caps.b @ rot.T + trans
        boxes = capsule_pixel_boxes(view.camera, a, b, caps.radius)
        live = np.flatnonzero((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
        if not live.size:
            return None
        u0, v0 = boxes[live, 0].min(), boxes[live, 1].min()
        u1, v1 = boxes[live, 2].max(), boxes[live, 3].max()
        depth = view.depth[v0:v1, u0:u1].copy()
        shade = np.full(depth.shape, np.nan, dtype=np.float32)
        owner = np.full(depth.shape, -1, dtype=np.int8)
        light = view.light.astype(np.float32)
        ambient, diffuse = self.appearance.ambient, self.appearance.diffuse
        for k in live:
            bu0, bv0, bu1, bv1 = boxes[k]
            x, y = view.x[bv0:bv1, bu0:bu1], view.y[bv0:bv1, bu0:bu1]
            ak, bk, rk = a[k].astype(np.float32), b[k].astype(np.float32), float(caps.radius[k])
            t = camera_capsule_depth(x, y, ak, bk, rk)
            window = (slice(bv0 - v0, bv1 - v0), slice(bu0 - u0, bu1 - u0))
            sub_depth = depth[window]
            closer = t < sub_depth  # a NaN background depth (no valid ray) is never beaten
            if not closer.any():
                continue
            tc = t[closer]
            hit = np.stack([x[closer] * tc, y[closer] * tc, tc], axis=-1)
            lambert = capsule_normal(hit, ak, bk, rk) @ light
            sub_depth[closer] = t[closer]
            shade[window][closer] = (
                ambient + diffuse * np.maximum(lambert, 0) + BOUNCE * np.maximum(-lambert, 0)
            )
            owner[window][closer] = caps.owner[k]
        body = owner >= 0
        rows, cols = np.nonzero(body)
        return _Raster(rows + v0, cols + u0, shade[body], owner[body])

    def _paint(self, view: _View, image: np.ndarray, raster: _Raster) -> None:
        """Write the shaded fur of the rasterised pixels into ``image`` (in place)."""
        if view.albedo.ndim == 2:  # Bayer: the fur value depends on the pixel's colour filter
            value = view.albedo[raster.rows % 2, raster.cols % 2] * raster.shade
        elif image.ndim == 3:
            value = raster.shade[:, None] * view.albedo
        else:
            value = raster.shade * view.albedo[0]
        image[raster.rows, raster.cols] = np.clip(np.rint(value), 0, 255).astype(np.uint8)

    def _add_noise(self, image: np.ndarray, camera_index: int, frame: int) -> np.ndarray:
        offset = int(
            np.random.default_rng([self.noise_seed, camera_index, frame]).integers(NOISE_BANK_PAD)
        )
        n = image.size
        up = self._noise_up[offset : offset + n].reshape(image.shape)
        down = self._noise_down[offset : offset + n].reshape(image.shape)
        flat = image.reshape(image.shape[0], -1)  # cv2 saturating arithmetic on 2-D views
        cv2.add(flat, up.reshape(flat.shape), dst=flat)
        cv2.subtract(flat, down.reshape(flat.shape), dst=flat)
        return image
