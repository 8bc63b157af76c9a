"""A generated rig with the geometry of the paper's studio (Bala et al. 2020).

World frame (metres): origin at the centre of the enclosure floor; ``x`` and ``y``
horizontal, both in ``[-1.225, 1.225]``; ``z`` up, in ``[0, 2.75]``. The four walls are
``y = -1.225`` (the gate wall), ``x = +1.225``, ``y = +1.225`` and ``x = -1.225``, in
that (counter-clockwise seen from above) order.

The paper's 62 cameras sit on two rings (``LOWER_RING_Z_M``, ``UPPER_RING_Z_M``) on the
perimeter: on each ring, every wall carries a corner camera at its start corner, aimed
at 45 degrees across the enclosure, and 7 cameras along the wall on a 2.45/8 m grid
(~31 cm apart); the gate wall leaves the middle grid slot free for the gate. That is
16 + 16 + 16 + 14 = 62. The lower ring looks slightly upward at the middle of the
volume, the upper ring down toward the floor centre; aim points alternate a little
along each wall so that the views spread over the volume. Any other count ``n >= 2``
spreads the cameras uniformly along both rings (the upper ring offset by half a step).

Cameras are named ``cam_1`` .. ``cam_N`` in generation order (lower ring, then upper
ring, each counter-clockwise from the gate wall's start corner); keep that order,
never sort the names as text.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from inference.geometry.camera import Camera
from inference.geometry.rig import Rig

ENCLOSURE_SIZE_M = (2.45, 2.45, 2.75)  # x, y, z (height)
HALF_WIDTH_M = ENCLOSURE_SIZE_M[0] / 2.0
PAPER_CAMERA_COUNT = 62
IMAGE_SIZE = (1280, 1024)  # width, height

LOWER_RING_Z_M = 0.95
UPPER_RING_Z_M = 2.45
# Aim heights: the lower ring looks slightly upward at the middle of the volume, the
# upper ring down toward the floor centre (not onto the floor, so the far wall's
# upper half stays in view).
LOWER_AIM_Z_M = 1.35
UPPER_AIM_Z_M = 0.55
# Alternating along-wall shift of the aim points, so neighbouring views differ.
AIM_SPREAD_M = 0.25
# Grid slots per wall per ring (slot 0 is the corner camera); the gate takes the middle.
SLOTS_PER_WALL = 8
GATE_SLOT = 4

# The released calibration: f ~ 787 px, principal point at the image centre, two radial
# coefficients (pinhole model k1 k2 p1 p2). Both choices keep r_d(r) monotonic for all r,
# so points outside the field of view never fold back into the image.
PINHOLE_FOCAL_PX = 787.0
PINHOLE_DISTORTION = (-0.11, 0.04, 0.0, 0.0)
# A wider lens for the fisheye variant (OpenCV fisheye, k1..k4): ~122 deg horizontally.
FISHEYE_FOCAL_PX = 600.0
FISHEYE_DISTORTION = (-0.02, 0.004, -0.001, 0.0001)


class Wall(enum.Enum):
    """The enclosure's walls, counter-clockwise seen from above; the value names the wall's plane."""

    GATE = "y=-1.225"
    EAST = "x=+1.225"
    NORTH = "y=+1.225"
    WEST = "x=-1.225"


# Start corner and unit direction along each wall (counter-clockwise).
_WALL_GEOMETRY: dict[Wall, tuple[tuple[float, float], tuple[float, float]]] = {
    Wall.GATE: ((-HALF_WIDTH_M, -HALF_WIDTH_M), (1.0, 0.0)),
    Wall.EAST: ((HALF_WIDTH_M, -HALF_WIDTH_M), (0.0, 1.0)),
    Wall.NORTH: ((HALF_WIDTH_M, HALF_WIDTH_M), (-1.0, 0.0)),
    Wall.WEST: ((-HALF_WIDTH_M, HALF_WIDTH_M), (0.0, -1.0)),
}
_WALLS = tuple(Wall)


class Ring(enum.Enum):
    LOWER = "lower"
    UPPER = "upper"


@dataclass(frozen=True)
class CameraMount:
    """Where one generated camera hangs and what it looks at (world frame, metres)."""

    name: str
    ring: Ring
    wall: Wall
    corner: bool  # a corner camera, aimed at 45 degrees to both walls
    position: tuple[float, float, float]
    target: tuple[float, float, float]


def interior_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(lower corner (3,), upper corner (3,)) of the enclosure interior, metres."""
    lo = np.array([-HALF_WIDTH_M, -HALF_WIDTH_M, 0.0])
    hi = np.array([HALF_WIDTH_M, HALF_WIDTH_M, ENCLOSURE_SIZE_M[2]])
    return lo, hi


def enclosure_center() -> np.ndarray:
    """(3,) the centre of the enclosure volume, metres."""
    lo, hi = interior_bounds()
    return (lo + hi) / 2.0


def _ring_heights(ring: Ring) -> tuple[float, float]:
    if ring is Ring.LOWER:
        return LOWER_RING_Z_M, LOWER_AIM_Z_M
    return UPPER_RING_Z_M, UPPER_AIM_Z_M


def _mount(name: str, ring: Ring, wall: Wall, along_m: float, shift_sign: float) -> CameraMount:
    """A camera ``along_m`` metres along ``wall`` from its start corner."""
    (x0, y0), (dx, dy) = _WALL_GEOMETRY[wall]
    z, aim_z = _ring_heights(ring)
    x, y = x0 + dx * along_m, y0 + dy * along_m
    corner = along_m < 1e-9
    if corner:
        target_xy = (0.0, 0.0)  # the diagonal: 45 degrees to both walls
    else:
        target_xy = (dx * shift_sign * AIM_SPREAD_M, dy * shift_sign * AIM_SPREAD_M)
    return CameraMount(name, ring, wall, corner, (x, y, z), (*target_xy, aim_z))


def _paper_mounts() -> list[CameraMount]:
    mounts: list[CameraMount] = []
    step = ENCLOSURE_SIZE_M[0] / SLOTS_PER_WALL
    for ring in Ring:
        for wall in _WALLS:
            for slot in range(SLOTS_PER_WALL):
                if wall is Wall.GATE and slot == GATE_SLOT:
                    continue
                # Lower and upper rings shift their aims in opposite senses.
                sign = (1.0 if slot % 2 else -1.0) * (1.0 if ring is Ring.LOWER else -1.0)
                mounts.append(_mount(f"cam_{len(mounts) + 1}", ring, wall, slot * step, sign))
    return mounts


def _uniform_mounts(n_cameras: int) -> list[CameraMount]:
    side = ENCLOSURE_SIZE_M[0]
    perimeter = 4.0 * side
    counts = {Ring.LOWER: (n_cameras + 1) // 2, Ring.UPPER: n_cameras // 2}
    mounts: list[CameraMount] = []
    for ring, count in counts.items():
        step = perimeter / count
        offset = 0.5 * step if ring is Ring.UPPER else 0.0
        for i in range(count):
            s = (offset + i * step) % perimeter
            wall_index = min(int(s // side), 3)
            along = s - wall_index * side
            if side - along < 1e-9:  # a start corner of the next wall
                wall_index, along = (wall_index + 1) % 4, 0.0
            sign = 1.0 if i % 2 else -1.0
            mounts.append(_mount(f"cam_{len(mounts) + 1}", ring, _WALLS[wall_index], along, sign))
    return mounts


def studio_mounts(n_cameras: int = PAPER_CAMERA_COUNT) -> list[CameraMount]:
    """The mounts of :func:`studio_rig`, in camera order."""
    if isinstance(n_cameras, bool) or not isinstance(n_cameras, int | np.integer):
        raise ValueError(f"n_cameras must be an integer >= 2, got {n_cameras!r}")
    if n_cameras < 2:
        raise ValueError(f"n_cameras must be an integer >= 2, got {n_cameras}")
    if n_cameras == PAPER_CAMERA_COUNT:
        return _paper_mounts()
    return _uniform_mounts(int(n_cameras))


def studio_intrinsics(*, fisheye: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(matrix (3, 3), distortion (4,)) of the generated cameras."""
    focal = FISHEYE_FOCAL_PX if fisheye else PINHOLE_FOCAL_PX
    width, height = IMAGE_SIZE
    matrix = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    distortion = np.array(FISHEYE_DISTORTION if fisheye else PINHOLE_DISTORTION)
    return matrix, distortion


def studio_rig(n_cameras: int = PAPER_CAMERA_COUNT, *, fisheye: bool = False) -> Rig:
    """A deterministic rig with the paper's studio geometry; see the module docstring."""
    matrix, distortion = studio_intrinsics(fisheye=fisheye)
    return Rig(
        Camera.look_at(
            mount.name,
            np.array(mount.position),
            np.array(mount.target),
            size=IMAGE_SIZE,
            matrix=matrix,
            distortion=distortion,
            fisheye=fisheye,
        )
        for mount in studio_mounts(n_cameras)
    )
