"""Ray intersections with the studio's shapes: capsules, upright barrels, the box interior.

Pure, vectorised functions. A ray is ``origin + t * direction``; directions need not
be unit length, and ``t`` is in units of the direction (with camera-frame directions
``(x, y, 1)`` it is the depth ``z``). Misses are ``inf``; only hits with ``t > 0`` count.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9


def capsule_entry(
    origin: np.ndarray,
    direction: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    radius: float | np.ndarray,
) -> np.ndarray:
    """Ray parameter where rays (..., 3) first enter capsules a-b of ``radius``; inf on a miss.

    Broadcasts over the leading axes of every argument (``a``, ``b`` (..., 3),
    ``radius`` (...)). ``a == b`` makes a sphere. Rays starting inside miss.
    """
    ba = b - a
    oa = origin - a
    baba = np.sum(ba * ba, axis=-1)
    bard = np.sum(ba * direction, axis=-1)
    baoa = np.sum(ba * oa, axis=-1)
    rdoa = np.sum(direction * oa, axis=-1)
    oaoa = np.sum(oa * oa, axis=-1)
    dd = np.sum(direction * direction, axis=-1)
    r2 = np.asarray(radius) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        # Infinite cylinder around the axis (scaled by |ba|^2), then the cap on the hit's side.
        qa = baba * dd - bard * bard
        qb = baba * rdoa - baoa * bard
        qc = baba * oaoa - baoa * baoa - r2 * baba
        h = qb * qb - qa * qc
        t_side = (-qb - np.sqrt(h)) / qa
        y = baoa + t_side * bard
        on_side = (h >= 0) & (qa > _EPS) & (y > 0) & (y < baba)
        oc = np.where((y > 0)[..., None] & (baba > 0)[..., None], origin - b, oa)
        cb = np.sum(direction * oc, axis=-1)
        cc = np.sum(oc * oc, axis=-1) - r2
        hc = cb * cb - dd * cc
        t_cap = (-cb - np.sqrt(hc)) / dd
        t = np.where(
            on_side, t_side, np.where((hc >= 0) & ((h >= 0) | (qa <= _EPS)), t_cap, np.inf)
        )
    return np.where(t > 0, t, np.inf)


def capsule_normal(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """(..., 3) outward unit normals of a capsule at surface points (..., 3)."""
    ba = b - a
    baba = float(ba @ ba)
    s = np.zeros(points.shape[:-1]) if baba == 0 else np.clip((points - a) @ ba / baba, 0.0, 1.0)
    return (points - a - s[..., None] * ba) / radius


def barrel_entry(
    origin: np.ndarray, direction: np.ndarray, barrels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of rays (..., 3) on upright barrels (B, 4: x, y, radius, height).

    Returns (t (...), index (...) of the barrel hit, -1 on a miss). A barrel is a
    cylinder standing on the floor with a closed top.
    """
    best = np.full(np.broadcast_shapes(origin.shape, direction.shape)[:-1], np.inf)
    which = np.full(best.shape, -1, dtype=np.intp)
    for i, (cx, cy, r, height) in enumerate(np.asarray(barrels, dtype=np.float64).reshape(-1, 4)):
        ox, oy, oz = origin[..., 0] - cx, origin[..., 1] - cy, origin[..., 2]
        dx, dy, dz = direction[..., 0], direction[..., 1], direction[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            qa = dx * dx + dy * dy
            qb = ox * dx + oy * dy
            h = qb * qb - qa * (ox * ox + oy * oy - r * r)
            t_side = (-qb - np.sqrt(h)) / qa
            z_side = oz + t_side * dz
            t_side = np.where(
                (h >= 0) & (z_side >= 0) & (z_side <= height) & (t_side > 0), t_side, np.inf
            )
            t_top = (height - oz) / dz
            xt, yt = ox + t_top * dx, oy + t_top * dy
            t_top = np.where((xt * xt + yt * yt <= r * r) & (t_top > 0), t_top, np.inf)
        t = np.minimum(t_side, t_top)
        closer = t < best
        best = np.where(closer, t, best)
        which = np.where(closer, i, which)
    return best, which


def box_exit(
    origin: np.ndarray, direction: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where rays (..., 3) from inside a box leave it: (t (...), face (...)).

    Faces are numbered 2*axis + (0 at the lower bound, 1 at the upper): 4 is the floor,
    5 the ceiling.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(direction > 0, upper, lower)
        t_axes = (bound - origin) / direction
    t_axes = np.where(np.isfinite(t_axes) & (np.abs(direction) > _EPS), t_axes, np.inf)
    axis = np.argmin(t_axes, axis=-1)
    t = np.take_along_axis(t_axes, axis[..., None], axis=-1)[..., 0]
    upper_side = np.take_along_axis(direction, axis[..., None], axis=-1)[..., 0] > 0
    return np.maximum(t, 0.0), 2 * axis + upper_side


def camera_capsule_depth(
    x: np.ndarray, y: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float
) -> np.ndarray:
    """Depth where camera rays ``(x, y, 1)`` (arrays of one shape) enter capsule a-b.

    The renderer's hot path: :func:`capsule_entry` with the origin at the camera centre
    and camera-frame directions, written out per component so that every per-pixel
    step is one elementwise operation (no reductions over a trailing axis of 3).
    ``a``, ``b`` (3,) are in camera coordinates. Returns inf on a miss.
    """
    ba = b - a
    baba = float(ba @ ba)
    r2 = float(radius) * float(radius)
    dd = x * x + y * y + 1.0

    def cap(centre: np.ndarray) -> np.ndarray:
        cb = -(centre[0] * x + centre[1] * y + centre[2])
        hc = cb * cb - dd * (float(centre @ centre) - r2)
        with np.errstate(invalid="ignore"):
            return np.where(hc >= 0, (-cb - np.sqrt(np.maximum(hc, 0))) / dd, np.inf)

    if baba == 0.0:
        t = cap(a)
    else:
        baoa = -float(ba @ a)
        bard = ba[0] * x + ba[1] * y + ba[2]
        rdoa = -(a[0] * x + a[1] * y + a[2])
        qa = baba * dd - bard * bard
        qb = baba * rdoa - baoa * bard
        qc = baba * float(a @ a) - baoa * baoa - r2 * baba
        h = qb * qb - qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):
            t_side = (-qb - np.sqrt(np.maximum(h, 0))) / qa
        along = baoa + t_side * bard
        hit = h >= 0
        on_side = hit & (qa > _EPS) & (along > 0) & (along < baba)
        t_cap = np.where(along > 0, cap(b), cap(a))
        t = np.where(on_side, t_side, np.where(hit | (qa <= _EPS), t_cap, np.inf))
    return np.where(t > 0, t, np.inf)
