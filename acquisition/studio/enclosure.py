"""The enclosure the synthetic macaques move in: walls, floor, ceiling and barrel perches.

World frame of :mod:`inference.geometry.studio_rig`: origin at the centre of the floor,
``x``/``y`` in ``[-1.225, 1.225]``, ``z`` up in ``[0, 2.75]`` metres. Barrels are
upright cylinders standing on the floor; their tops are the perches animals jump between.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from inference.geometry.studio_rig import ENCLOSURE_SIZE_M, HALF_WIDTH_M

HEIGHT_M = ENCLOSURE_SIZE_M[2]


class WallFinish(enum.Enum):
    """Colour of the walls: the paper's beige panels or a chroma-key green."""

    BEIGE = "beige"
    GREEN = "green"


@dataclass(frozen=True)
class Barrel:
    """An upright cylinder on the floor: centre (x, y), radius and height in metres."""

    x_m: float
    y_m: float
    radius_m: float
    height_m: float

    @property
    def top(self) -> np.ndarray:
        """(3,) centre of the barrel's top disk."""
        return np.array([self.x_m, self.y_m, self.height_m])


# Three perches about 1.1-1.3 m apart: far enough for a jump, close enough to reach.
DEFAULT_BARRELS = (
    Barrel(-0.55, 0.50, 0.24, 0.60),
    Barrel(0.60, 0.40, 0.24, 0.75),
    Barrel(0.05, -0.55, 0.24, 0.50),
)


@dataclass(frozen=True)
class Enclosure:
    """The box interior and the barrels in it."""

    half_width_m: float = HALF_WIDTH_M
    height_m: float = HEIGHT_M
    barrels: tuple[Barrel, ...] = DEFAULT_BARRELS
    finish: WallFinish = WallFinish.BEIGE

    def __post_init__(self) -> None:
        for i, barrel in enumerate(self.barrels):
            reach = max(abs(barrel.x_m), abs(barrel.y_m)) + barrel.radius_m
            if reach > self.half_width_m or not 0 < barrel.height_m < self.height_m:
                raise ValueError(
                    f"barrel {i} at ({barrel.x_m}, {barrel.y_m}) radius {barrel.radius_m} "
                    f"height {barrel.height_m} does not fit inside the enclosure"
                )

    @property
    def lower(self) -> np.ndarray:
        """(3,) lower corner of the interior."""
        return np.array([-self.half_width_m, -self.half_width_m, 0.0])

    @property
    def upper(self) -> np.ndarray:
        """(3,) upper corner of the interior."""
        return np.array([self.half_width_m, self.half_width_m, self.height_m])

    def barrel_array(self) -> np.ndarray:
        """(B, 4) barrels as rows of x, y, radius, height."""
        return np.array(
            [[b.x_m, b.y_m, b.radius_m, b.height_m] for b in self.barrels], dtype=np.float64
        ).reshape(-1, 4)

    def floor_clear(self, xy: np.ndarray, margin_m: float) -> np.ndarray:
        """(...,) True where floor points (..., 2) are ``margin_m`` clear of walls and barrels."""
        xy = np.asarray(xy, dtype=np.float64)
        inside = np.all(np.abs(xy) <= self.half_width_m - margin_m, axis=-1)
        for b in self.barrels:
            gap = np.hypot(xy[..., 0] - b.x_m, xy[..., 1] - b.y_m) - b.radius_m
            inside &= gap >= margin_m
        return inside

    def segment_clear(self, start: np.ndarray, end: np.ndarray, margin_m: float) -> bool:
        """True when the floor segment start->end (2,) keeps ``margin_m`` from every barrel."""
        start = np.asarray(start, dtype=np.float64)
        end = np.asarray(end, dtype=np.float64)
        span = end - start
        length2 = float(span @ span)
        for b in self.barrels:
            centre = np.array([b.x_m, b.y_m])
            s = 0.0 if length2 == 0 else float(np.clip((centre - start) @ span / length2, 0, 1))
            if np.linalg.norm(start + s * span - centre) < b.radius_m + margin_m:
                return False
        return True


@dataclass(frozen=True)
class Support:
    """A plane the animal rests on: points p with ``normal @ p == offset``, normal inward."""

    normal: np.ndarray
    offset: float


@dataclass(frozen=True)
class Wall:
    """A wall: its start corner and along-direction (floor xy), and its inward normal."""

    corner: np.ndarray
    along: np.ndarray
    normal: np.ndarray
    length_m: float

    def point(self, along_m: float | np.ndarray, z_m: float | np.ndarray) -> np.ndarray:
        """(..., 3) points on the wall plane."""
        along_m, z_m = np.broadcast_arrays(np.asarray(along_m, float), np.asarray(z_m, float))
        xy = self.corner + along_m[..., None] * self.along
        return np.concatenate([xy, z_m[..., None]], axis=-1)

    def support(self) -> Support:
        normal = np.array([*self.normal, 0.0])
        return Support(normal, float(normal[:2] @ self.corner))


def walls_of(enclosure: Enclosure) -> tuple[Wall, ...]:
    """The four walls counter-clockwise from the gate wall (y = -half width)."""
    h = enclosure.half_width_m
    specs = (((-h, -h), (1, 0)), ((h, -h), (0, 1)), ((h, h), (-1, 0)), ((-h, h), (0, -1)))
    return tuple(
        Wall(np.array(c, float), np.array(d, float), np.array([-d[1], d[0]], float), 2 * h)
        for c, d in specs
    )
