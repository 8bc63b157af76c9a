"""Synthetic calibration data: boards (and textured boxes) seen through the geometry's camera model.

Rendering is by inverse mapping, exact for the lens model: every (super-sampled) pixel is
undistorted to a ray, the ray meets the board plane, and the printed pattern is looked up
there. Only the board's bounding box in the image is traced. Corner detection noise then
comes from the detector itself (anti-aliased edges, sensor noise), as with a real camera.

Poses are board-to-camera ``(R (3, 3), t (3,))`` (``x_cam = R p + t``) or board-to-world.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from inference.calibration.board import Board, BoardKind, Detection
from inference.calibration.observations import camera_at_origin
from inference.geometry import Camera, Rig, rodrigues_to_matrix

Pose = tuple[np.ndarray, np.ndarray]
BACKGROUND_GREY = 110
SENSOR_NOISE_GREY = 2.0
# Fewest corners a synthetic view must show, and the steepest view of a board (degrees
# between its normal and the ray) for which a detector still finds it.
MIN_VISIBLE_CORNERS = 6
MAX_VIEW_ANGLE_DEG = 65.0


# Rays are interpolated bilinearly from an undistortion grid this many pixels apart; the
# lens field is smooth: the error is ~1e-3 px, 0.004 px in the fisheye corners (tested).
RAY_GRID_STEP_PX = 4
_ray_grids: dict[tuple, np.ndarray] = {}


def _ray_grid(camera: Camera) -> np.ndarray:
    """(H/step + 3, W/step + 3, 3) unit ray directions on a coarse pixel grid."""
    key = (camera.size, camera.matrix.tobytes(), camera.distortion.tobytes(), camera.fisheye)
    grid = _ray_grids.get(key)
    if grid is None:
        width, height = camera.size
        step = RAY_GRID_STEP_PX
        us = np.arange(-step, width + 2 * step, step, dtype=np.float64)
        vs = np.arange(-step, height + 2 * step, step, dtype=np.float64)
        uu, vv = np.meshgrid(us, vs)
        xy = camera.undistort(np.stack([uu, vv], axis=-1))
        # Unit directions, not normalised x/z, y/z: those blow up toward 90 degrees off
        # axis (fisheye corners), where linear interpolation of them is poor.
        grid = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1)
        grid /= np.linalg.norm(grid, axis=-1, keepdims=True)
        if len(_ray_grids) > 64:
            _ray_grids.clear()
        _ray_grids[key] = grid
    return grid


def _rays(camera: Camera, supersample: int, box: tuple[int, int, int, int]) -> np.ndarray:
    """(h*s, w*s, 3) ray directions of the sub-pixel samples of ``box`` = (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    us = (np.arange(x0, x1)[:, None] + offsets[None, :]).ravel()
    vs = (np.arange(y0, y1)[:, None] + offsets[None, :]).ravel()
    grid = _ray_grid(camera)
    step = RAY_GRID_STEP_PX
    gu, gv = (us + step) / step, (vs + step) / step
    iu, iv = np.floor(gu).astype(np.intp), np.floor(gv).astype(np.intp)
    fu, fv = (gu - iu)[None, :, None], (gv - iv)[:, None, None]
    top = grid[iv][:, iu] * (1 - fu) + grid[iv][:, iu + 1] * fu
    bottom = grid[iv + 1][:, iu] * (1 - fu) + grid[iv + 1][:, iu + 1] * fu
    return top * (1 - fv) + bottom * fv


def _outline_pixels(camera: Camera, pose: Pose, polygon: np.ndarray) -> np.ndarray:
    """(K, 2) pixels of densely sampled edges of a planar polygon (M, 2) in plane coordinates."""
    r, t = pose
    edges = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        s = np.linspace(0.0, 1.0, 24)[:, None]
        edges.append(a + s * (b - a))
    plane = np.concatenate(edges)
    cam = np.hstack([plane, np.zeros((plane.shape[0], 1))]) @ r.T + t
    world_free = camera_at_origin(camera)
    return world_free.project(cam)


def render_plane(
    camera: Camera,
    pose: Pose,
    texture: Callable[[np.ndarray, np.ndarray], np.ndarray],
    extent: tuple[float, float, float, float],
    *,
    image: np.ndarray | None = None,
    supersample: int = 3,
) -> np.ndarray:
    """Draw a textured plane into ``image`` (grey uint8, the camera's size; a new grey one if None).

    ``pose`` maps plane coordinates (x, y, 0) to camera coordinates; ``texture(x, y)`` gives
    grey levels 0..255 or -1 (transparent) at plane coordinates; ``extent`` = (x0, y0, x1, y1)
    bounds the texture. Pixels whose samples miss the plane keep the image's value.
    """
    width, height = camera.size
    if image is None:
        image = np.full((height, width), BACKGROUND_GREY, dtype=np.uint8)
    x0, y0, x1, y1 = extent
    polygon = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    pixels = _outline_pixels(camera, pose, polygon)
    if not np.all(np.isfinite(pixels)):
        raise ValueError(
            f"camera {camera.name!r}: the plane crosses the camera's image plane; pick a pose in front of it"
        )
    lo = np.floor(pixels.min(axis=0)).astype(int) - 2
    hi = np.ceil(pixels.max(axis=0)).astype(int) + 3
    box = (max(lo[0], 0), max(lo[1], 0), min(hi[0], width), min(hi[1], height))
    if box[0] >= box[2] or box[1] >= box[3]:
        return image
    r, t = pose
    rays = _rays(camera, supersample, box)
    normal = r[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (normal @ t) / (rays @ normal)
    hits = rays * depth[..., None] - t
    plane = hits @ r  # R^T (X - t), row vectors
    values = texture(plane[..., 0], plane[..., 1]).astype(np.float64)
    valid = (depth > 0) & (values >= 0)
    bx0, by0, bx1, by1 = box
    patch = image[by0:by1, bx0:bx1].astype(np.float64)
    base = np.repeat(np.repeat(patch, supersample, axis=0), supersample, axis=1)
    samples = np.where(valid, values, base)
    h, w = by1 - by0, bx1 - bx0
    averaged = samples.reshape(h, supersample, w, supersample).mean(axis=(1, 3))
    image[by0:by1, bx0:bx1] = np.clip(np.rint(averaged), 0, 255).astype(np.uint8)
    return image


def render_board(
    camera: Camera,
    board: Board,
    pose: Pose,
    *,
    rng: np.random.Generator | None = None,
    supersample: int = 3,
) -> np.ndarray:
    """A grey image of ``board`` at board-to-camera ``pose``, with sensor noise when ``rng`` is given."""
    x0, y0, x1, y1 = board.outline_m
    s = board.square_m
    extent = (x0 - s, y0 - s, x1 + s, y1 + s)
    image = render_plane(camera, pose, board.texture, extent, supersample=supersample)
    if rng is not None:
        noisy = image + rng.normal(0.0, SENSOR_NOISE_GREY, image.shape)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image


# -- projected corners (detection noise without rendering) ----------------------------------


def project_board(
    camera: Camera,
    board: Board,
    pose: Pose,
    *,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Detection | None:
    """The corners a detector would report for ``board`` at board-to-camera ``pose``.

    Corners outside the image (with a 10 px margin) are dropped; ``None`` where the board
    faces away, is seen too obliquely, or shows fewer than ``MIN_VISIBLE_CORNERS``. A
    checkerboard is all or nothing (its detector needs every corner).
    """
    r, t = pose
    points = board.object_points @ r.T + t
    normal = r[:, 2]
    centre = points.mean(axis=0)
    cos_angle = float(normal @ centre) / float(np.linalg.norm(centre))
    if cos_angle < np.cos(np.radians(MAX_VIEW_ANGLE_DEG)) or np.any(points[:, 2] <= 0.05):
        return None
    free = camera_at_origin(camera)
    pixels = free.project(points)
    width, height = camera.size
    margin = 10.0
    inside = (
        np.isfinite(pixels).all(axis=1)
        & (pixels[:, 0] > margin)
        & (pixels[:, 0] < width - 1 - margin)
        & (pixels[:, 1] > margin)
        & (pixels[:, 1] < height - 1 - margin)
    )

    if board.kind is BoardKind.CHECKERBOARD and not inside.all():
        return None
    if inside.sum() < MIN_VISIBLE_CORNERS:
        return None
    ids = np.flatnonzero(inside)
    corners = pixels[ids]
    if noise_px > 0:
        if rng is None:
            raise ValueError("noise_px > 0 needs an rng")
        corners = corners + rng.normal(0.0, noise_px, corners.shape)
    return Detection(ids, corners)


# -- pose samplers ---------------------------------------------------------------------------


def _rotation_facing(normal_toward: np.ndarray, spin: float) -> np.ndarray:
    """A board-to-frame rotation whose board z axis points along -``normal_toward`` (the
    printed face toward that direction), turned by ``spin`` radians about the normal."""
    z = -normal_toward / np.linalg.norm(normal_toward)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    base = np.stack([x, y, z], axis=1)
    return base @ rodrigues_to_matrix(np.array([0.0, 0.0, spin]))


def intrinsic_views(
    camera: Camera, board: Board, n_views: int, rng: np.random.Generator
) -> list[Pose]:
    """Board-to-camera poses of a board waved in front of one camera: spread over the image,
    at 0.5-1.6 m, tilted up to 45 degrees, every corner in view."""
    free = camera_at_origin(camera)
    width, height = camera.size
    centre_offset = board.object_points.mean(axis=0)
    poses: list[Pose] = []
    attempts = 0
    while len(poses) < n_views:
        attempts += 1
        if attempts > 200 * n_views:
            raise RuntimeError(f"could not place {n_views} board views in camera {camera.name!r}")
        target = np.array([rng.uniform(0.1, 0.9) * width, rng.uniform(0.1, 0.9) * height])
        ray = free.undistort(target)
        direction = np.array([ray[0], ray[1], 1.0])
        depth = rng.uniform(0.5, 1.6)
        centre = direction / np.linalg.norm(direction) * depth
        tilt_axis = rng.normal(size=3)
        tilt_axis[2] = 0.0
        tilt_axis /= np.linalg.norm(tilt_axis)
        tilt = np.radians(rng.uniform(0.0, 45.0))
        facing = rodrigues_to_matrix(tilt_axis * tilt) @ np.array([0.0, 0.0, 1.0])
        r = _rotation_facing(-facing, rng.uniform(-np.pi, np.pi))
        t = centre - r @ centre_offset
        found = project_board(camera, board, (r, t))
        if found is not None and found.ids.size == board.object_points.shape[0]:
            poses.append((r, t))
    return poses


def studio_board_poses(
    rig: Rig, board: Board, n_poses: int, rng: np.random.Generator, *, min_cameras: int = 2
) -> list[Pose]:
    """Board-to-world poses of a board carried through the studio volume, each facing a
    random camera roughly, and seen by at least ``min_cameras`` cameras."""
    centres = rig.centers
    centre_offset = board.object_points.mean(axis=0)
    poses: list[Pose] = []
    attempts = 0
    while len(poses) < n_poses:
        attempts += 1
        if attempts > 200 * n_poses:
            raise RuntimeError(
                f"could not place {n_poses} board poses seen by {min_cameras} cameras"
            )
        position = np.array([rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7), rng.uniform(0.4, 1.9)])
        toward = centres[rng.integers(len(rig))] - position
        toward = toward / np.linalg.norm(toward) + rng.normal(0.0, 0.25, 3)
        r = _rotation_facing(toward, rng.uniform(-np.pi, np.pi))
        t = position - r @ centre_offset
        seen = sum(project_board(c, board, camera_from_world(c, (r, t))) is not None for c in rig)
        if seen >= min_cameras:
            poses.append((r, t))
    return poses


def camera_from_world(camera: Camera, board_to_world: Pose) -> Pose:
    """The board-to-camera pose of a board at ``board_to_world``."""
    r, t = board_to_world
    return camera.rotation @ r, camera.rotation @ t + camera.tvec


def perturb_camera(camera: Camera, *, shift_m: np.ndarray, turn_rvec: np.ndarray) -> Camera:
    """``camera`` moved by ``shift_m`` (world, metres) and turned by ``turn_rvec`` (camera frame)."""
    from inference.geometry import matrix_to_rodrigues

    rotation = rodrigues_to_matrix(turn_rvec) @ camera.rotation
    centre = camera.center + np.asarray(shift_m, dtype=np.float64)
    return Camera(
        camera.name,
        camera.size,
        camera.matrix,
        camera.distortion,
        matrix_to_rodrigues(rotation),
        -rotation @ centre,
        camera.fisheye,
    )


# -- a textured box (structure from motion) ----------------------------------------------------


def noise_texture(size_px: int, rng: np.random.Generator) -> np.ndarray:
    """(size_px, size_px) uint8 non-repeating texture: blobs at several scales, full contrast."""
    import cv2

    total = np.zeros((size_px, size_px))
    cells = 8
    while (
        cells <= size_px // 4
    ):  # octaves down to 4-texel blobs, equal weight: detail at every scale
        coarse = rng.normal(size=(cells, cells))
        total += cv2.resize(coarse, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
        cells *= 2
    lo, hi = np.percentile(total, [2, 98])
    return np.clip((total - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class TexturedBox:
    """An axis-aligned box (world frame) with its own texture on each of its five visible
    faces (not the bottom); ``texel_m`` metres a texel."""

    lo: np.ndarray
    hi: np.ndarray
    textures: tuple[np.ndarray, ...]
    texel_m: float

    def faces(self) -> list[tuple[Pose, tuple[float, float, float, float], int]]:
        """(plane-to-world pose, extent, texture index) of every face; plane z is the outward normal's opposite."""
        lo, hi = self.lo, self.hi
        size = hi - lo
        out = []
        # Each face: origin corner, in-plane x and y unit axes (x cross y = inward normal).
        specs = [
            (
                np.array([lo[0], lo[1], hi[2]]),
                np.array([1.0, 0, 0]),
                np.array([0, 1.0, 0]),
                size[0],
                size[1],
            ),  # top
            (
                np.array([lo[0], lo[1], lo[2]]),
                np.array([1.0, 0, 0]),
                np.array([0, 0, 1.0]),
                size[0],
                size[2],
            ),  # y = lo
            (
                np.array([hi[0], hi[1], lo[2]]),
                np.array([-1.0, 0, 0]),
                np.array([0, 0, 1.0]),
                size[0],
                size[2],
            ),  # y = hi
            (
                np.array([lo[0], hi[1], lo[2]]),
                np.array([0, -1.0, 0]),
                np.array([0, 0, 1.0]),
                size[1],
                size[2],
            ),  # x = lo
            (
                np.array([hi[0], lo[1], lo[2]]),
                np.array([0, 1.0, 0]),
                np.array([0, 0, 1.0]),
                size[1],
                size[2],
            ),  # x = hi
        ]
        for k, (origin, ax, ay, w, h) in enumerate(specs):
            r = np.stack([ax, ay, np.cross(ax, ay)], axis=1)
            out.append(((r, origin), (0.0, 0.0, float(w), float(h)), k))
        return out

    def texture_lookup(self, k: int):
        texture = self.textures[k]

        def lookup(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            col = np.clip((x / self.texel_m).astype(np.int64), 0, texture.shape[1] - 1)
            row = np.clip((y / self.texel_m).astype(np.int64), 0, texture.shape[0] - 1)
            out = texture[row, col].astype(np.int16)
            out[
                (x < 0)
                | (y < 0)
                | (x > texture.shape[1] * self.texel_m)
                | (y > texture.shape[0] * self.texel_m)
            ] = -1
            return out

        return lookup


def textured_box(
    lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator, *, texel_m: float = 0.003
) -> TexturedBox:
    side = int(np.ceil(float(np.max(np.asarray(hi) - np.asarray(lo))) / texel_m))
    return TexturedBox(
        np.asarray(lo, float),
        np.asarray(hi, float),
        tuple(noise_texture(side, rng) for _ in range(5)),
        texel_m,
    )


def render_box(
    camera: Camera,
    box: TexturedBox,
    *,
    rng: np.random.Generator | None = None,
    supersample: int = 2,
) -> np.ndarray:
    """A grey image of ``box`` (exact: a convex box's camera-facing faces never overlap)."""
    width, height = camera.size
    image = np.full((height, width), BACKGROUND_GREY, dtype=np.uint8)
    for (r, origin), extent, k in box.faces():
        normal_in = r[:, 2]
        if float(normal_in @ (origin - camera.center)) <= 0:  # the face looks away
            continue
        pose = camera_from_world(camera, (r, origin))
        image = render_plane(
            camera, pose, box.texture_lookup(k), extent, image=image, supersample=supersample
        )
    if rng is not None:
        noisy = image + rng.normal(0.0, SENSOR_NOISE_GREY, image.shape)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image
