"""Where a capsule can appear in a distorted image: its pixel bounding box.

A capsule is the union of spheres along its axis. Seen from the camera centre, a sphere
of centre ``c`` and radius ``r`` is outlined by its rim: the circle of tangent points,
centred at ``c (1 - r²/|c|²)`` with radius ``r sqrt(1 - r²/|c|²)``, perpendicular to the
line of sight. Projecting rim points of spheres sampled along the axis through the lens
model bounds the silhouette, distortion included; a margin covers what lies between
samples. A capsule that reaches the camera plane (an animal right beside a camera) is
first cut to its part with the axis at least ``MIN_DEPTH_M`` in front; rim points
still closer than that project towards the image border on their side, so the box is
extended to that border. A capsule enclosing the camera gets the whole image, one
entirely behind it none.
"""

from __future__ import annotations

import numpy as np

from inference.geometry.camera import Camera

MIN_DEPTH_M = 0.02
AXIS_SAMPLES = 7
RIM_SAMPLES = 12
MARGIN_PX = 2.0
MARGIN_FRACTION = 0.05  # 12 rim samples miss at most 1 - cos(15°) ≈ 3.4 % of the extent

_PHI = np.linspace(0.0, 2.0 * np.pi, RIM_SAMPLES, endpoint=False)


def _clip_to_front(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Capsule axes (K, 3) cut to their part with z >= MIN_DEPTH_M (unchanged where inside)."""
    za, zb = a[:, 2:3], b[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.nan_to_num((MIN_DEPTH_M - za) / (zb - za))  # where the axis meets the near plane
    crossing = a + np.clip(s, 0.0, 1.0) * (b - a)
    a_front = np.where(za < MIN_DEPTH_M, crossing, a)
    b_front = np.where(zb < MIN_DEPTH_M, crossing, b)
    return a_front, b_front


def _rim_points(a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(K, AXIS_SAMPLES * RIM_SAMPLES, 3) silhouette rim points of capsules a-b."""
    s = np.linspace(0.0, 1.0, AXIS_SAMPLES)[None, :, None]
    centres = a[:, None] + s * (b - a)[:, None]  # (K, S, 3)
    r = radius[:, None, None]
    distance = np.maximum(np.linalg.norm(centres, axis=-1, keepdims=True), 1e-12)
    sight = centres / distance
    helper = np.where(np.abs(sight[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(sight, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(sight, e1)
    ratio = np.clip(r / distance, 0.0, 1.0) ** 2
    rim_centre = centres * (1.0 - ratio)
    rim_radius = r * np.sqrt(1.0 - ratio)
    ring = np.cos(_PHI)[:, None] * e1[:, :, None] + np.sin(_PHI)[:, None] * e2[:, :, None]
    return (rim_centre[:, :, None] + rim_radius[:, :, None] * ring).reshape(len(a), -1, 3)


def _distance_to_origin(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) distance of the camera centre (origin) to each axis segment."""
    ba = b - a
    baba = np.sum(ba * ba, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.where(baba > 0, -np.sum(a * ba, axis=-1) / baba, 0.0), 0.0, 1.0)
    return np.linalg.norm(a + s[:, None] * ba, axis=-1)


def capsule_pixel_boxes(
    camera: Camera, a: np.ndarray, b: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """(K, 4) int boxes u0, v0, u1, v1 (exclusive ends, clipped to the image) of capsules.

    ``a``, ``b`` (K, 3) are capsule ends in camera coordinates, ``radius`` (K,) metres.
    An empty box (u1 <= u0 or v1 <= v0) means the capsule cannot be seen.
    """
    width, height = camera.size
    radius = np.asarray(radius, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    encloses = _distance_to_origin(a, b) <= radius * 1.001
    behind = ~encloses & (np.maximum(a[:, 2], b[:, 2]) + radius < MIN_DEPTH_M)
    axis_behind = np.maximum(a[:, 2], b[:, 2]) < MIN_DEPTH_M  # only its radius reaches forward
    a_front, b_front = _clip_to_front(a, b)
    rim = _rim_points(a_front, b_front, radius)
    z = rim[..., 2]
    front = z > MIN_DEPTH_M
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = camera.distort(rim[..., :2] / np.where(front, z, np.nan)[..., None])
    finite = np.all(np.isfinite(uv), axis=-1)
    limit = np.array([width, height])
    # Clip to just beyond the image first: the margin is relative to the visible extent.
    lo = np.clip(np.where(finite[..., None], uv, np.inf).min(axis=1), -1.0, limit + 1.0)
    hi = np.clip(np.where(finite[..., None], uv, -np.inf).max(axis=1), -1.0, limit + 1.0)
    pad = MARGIN_PX + MARGIN_FRACTION * np.maximum(hi - lo, 0.0)
    u0v0 = np.clip(np.floor(lo - pad), 0, limit)
    u1v1 = np.clip(np.ceil(hi + pad) + 1, 0, limit)
    # Rim points at the camera plane run off towards the border on their own side.
    near = ~front
    xy = rim[..., :2]
    u0v0 = np.where(np.any(near[..., None] & (xy < 0), axis=1), 0, u0v0)
    u1v1 = np.where(np.any(near[..., None] & (xy > 0), axis=1), limit, u1v1)
    boxes = np.concatenate([u0v0, u1v1], axis=-1).astype(np.intp)
    boxes[encloses | (axis_behind & ~behind)] = (0, 0, width, height)
    boxes[behind] = 0
    return boxes
