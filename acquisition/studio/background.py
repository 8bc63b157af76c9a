"""The static part of a view: walls, floor, ceiling and barrels, ray-cast once per camera.

Shading is Lambert under one ceiling light plus ambient; walls carry panel seams and
the floor a tile grid so that views have texture. Returns linear RGB albedo x light
in 0..255 and the depth (camera z) of every pixel, which the animal renderer uses so
that barrels hide the animals behind them.
"""

from __future__ import annotations

import numpy as np

from acquisition.studio.enclosure import Enclosure, WallFinish
from acquisition.studio.raycast import barrel_entry, box_exit

WALL_RGB = {WallFinish.BEIGE: (214.0, 196.0, 160.0), WallFinish.GREEN: (52.0, 168.0, 74.0)}
FLOOR_RGB = (128.0, 122.0, 112.0)
CEILING_RGB = (200.0, 200.0, 196.0)
BARREL_RGB = (48.0, 84.0, 150.0)
SEAM_FACTOR = 0.7
WALL_PANEL_M = 2.45 / 4.0
FLOOR_TILE_M = 0.35
SEAM_WIDTH_M = 0.012
LIGHT_POSITION_M = np.array([0.0, 0.0, 2.6])
AMBIENT = 0.45


def _seams(coordinate: np.ndarray, period_m: float) -> np.ndarray:
    """1 off the seams, SEAM_FACTOR on lines every ``period_m``."""
    phase = np.abs((coordinate + period_m / 2) % period_m - period_m / 2)
    return np.where(phase < SEAM_WIDTH_M / 2, SEAM_FACTOR, 1.0)


def render_background(
    origin: np.ndarray,
    rays_world: np.ndarray,
    enclosure: Enclosure,
    *,
    wall_rgb: tuple[float, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Shade rays (H, W, 3) from camera centre ``origin`` (3,).

    ``wall_rgb`` overrides the colour of the enclosure's wall finish (training-data
    randomisation).
    ``rays_world`` are world directions whose camera-z component is 1 (so a hit's ray
    parameter is its depth). Returns (rgb (H, W, 3) float32 in 0..255, depth (H, W)
    float32); rays that are NaN (outside a fisheye's image circle) give black and NaN.
    """
    t_box, face = box_exit(origin, rays_world, enclosure.lower, enclosure.upper)
    t_barrel, barrel = barrel_entry(origin, rays_world, enclosure.barrel_array())
    on_barrel = t_barrel < t_box
    t = np.where(on_barrel, t_barrel, t_box)
    hit = origin + t[..., None] * rays_world

    normal = np.zeros_like(hit)
    axis = face // 2
    sign = np.where(face % 2 == 1, -1.0, 1.0)  # the inward normal of each face
    np.put_along_axis(normal, axis[..., None], sign[..., None], axis=-1)
    rgb = np.empty_like(hit)
    wall = axis < 2
    rgb[wall] = WALL_RGB[enclosure.finish] if wall_rgb is None else wall_rgb
    rgb[face == 4] = FLOOR_RGB
    rgb[face == 5] = CEILING_RGB
    along = np.where(axis == 0, hit[..., 1], hit[..., 0])
    texture = np.where(wall, _seams(along, WALL_PANEL_M) * _seams(hit[..., 2], WALL_PANEL_M), 1.0)
    floor_texture = _seams(hit[..., 0], FLOOR_TILE_M) * _seams(hit[..., 1], FLOOR_TILE_M)
    texture = np.where(face == 4, floor_texture, texture)

    barrels = enclosure.barrel_array()
    if barrels.size:
        centre = barrels[np.maximum(barrel, 0)]
        side = np.stack(
            [hit[..., 0] - centre[..., 0], hit[..., 1] - centre[..., 1], np.zeros(t.shape)], axis=-1
        )
        side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-9)
        top = np.abs(hit[..., 2] - centre[..., 3]) < 1e-6
        barrel_normal = np.where(top[..., None], [0.0, 0.0, 1.0], side)
        normal = np.where(on_barrel[..., None], barrel_normal, normal)
        rgb = np.where(on_barrel[..., None], BARREL_RGB, rgb)
        # Hoops around the barrel: darker bands at a third and two thirds of its height.
        band = np.abs(((hit[..., 2] / centre[..., 3]) * 3.0 + 0.5) % 1.0 - 0.5) < 0.04
        texture = np.where(on_barrel, np.where(band & ~top, SEAM_FACTOR, 1.0), texture)

    to_light = LIGHT_POSITION_M - hit
    distance = np.linalg.norm(to_light, axis=-1)
    lambert = np.clip(np.sum(normal * to_light, axis=-1) / np.maximum(distance, 1e-9), 0.0, 1.0)
    light = AMBIENT + (1.0 - AMBIENT) * lambert / (1.0 + 0.12 * distance * distance)
    shaded = rgb * (light * texture)[..., None]
    invalid = ~np.all(np.isfinite(rays_world), axis=-1)
    shaded[invalid] = 0.0
    depth = np.where(invalid, np.nan, t)
    return shaded.astype(np.float32), depth.astype(np.float32)
