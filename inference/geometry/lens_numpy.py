"""Batched NumPy lens maths: the equations of ``Camera`` over every view at once.

:class:`~inference.geometry.camera.Camera` is the authority on the lens model (OpenCV
pinhole k1 k2 p1 p2 [k3], fisheye k1..k4); this is the one NumPy implementation of it
over many views, on the packed camera array of :mod:`inference.geometry.packed_cameras`
(views on the last axis of every input), used by the NumPy triangulation path and by
sequence refinement. Newton iterations run only on the points not yet converged, with the
constants :mod:`inference.geometry.lens_numba` (the compiled twin) also uses. Tests hold
both to ``Camera.undistort``, ``Camera.project`` and finite differences of
``Camera.distort``.
"""

from __future__ import annotations

import numpy as np

from inference.geometry.packed_cameras import (
    COL_CX,
    COL_CY,
    COL_DIST,
    COL_FISHEYE,
    COL_FX,
    COL_FY,
    COL_SKEW,
    COL_T,
    UNDISTORT_MAX_ITERATIONS,
    UNDISTORT_TOLERANCE,
)


def undistort(cam: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., V) distorted pixels -> (..., V) undistorted normalised x, y (all views at once).

    Newton iterations run on the still-unconverged points only (NaN stays NaN).
    """
    _check_views(cam, u, "pixels")
    yd = (v - cam[:, COL_CY]) / cam[:, COL_FY]
    xd = (u - cam[:, COL_CX] - cam[:, COL_SKEW] * yd) / cam[:, COL_FX]
    shape = xd.shape
    view = np.broadcast_to(np.arange(cam.shape[0]), shape).reshape(-1)
    xd, yd = xd.reshape(-1), yd.reshape(-1)
    x, y = xd.copy(), yd.copy()
    d = cam[:, COL_DIST : COL_DIST + 5]
    fisheye = cam[:, COL_FISHEYE] != 0.0
    distorted = np.any(d != 0.0, axis=1)
    radial_only = ~fisheye & (d[:, 2] == 0.0) & (d[:, 3] == 0.0)
    finite = np.isfinite(xd) & np.isfinite(yd)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        todo = np.flatnonzero(finite & radial_only[view] & distorted[view])
        if todo.size:
            x[todo], y[todo] = _undistort_radial(d[view[todo]], xd[todo], yd[todo])
        todo = np.flatnonzero(finite & ~radial_only[view] & ~fisheye[view] & distorted[view])
        if todo.size:
            x[todo], y[todo] = _undistort_pinhole(d[view[todo]], xd[todo], yd[todo])
        todo = np.flatnonzero(finite & fisheye[view])
        if todo.size:
            x[todo], y[todo] = _undistort_fisheye(d[view[todo]], xd[todo], yd[todo])
    return x.reshape(shape), y.reshape(shape)


def _undistort_radial(
    d: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """1D Newton on r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6) (pinhole without tangential terms)."""
    k1, k2, k3 = d[:, 0], d[:, 1], d[:, 4]
    rd2 = xd * xd + yd * yd
    rd = np.sqrt(rd2)
    r = rd / (1.0 + rd2 * (k1 + rd2 * (k2 + rd2 * k3)))
    active = np.arange(xd.size)
    for _ in range(UNDISTORT_MAX_ITERATIONS):
        if active.size == 0:
            break
        ra = r[active]
        a1, a2, a3 = k1[active], k2[active], k3[active]
        r2 = ra * ra
        g = ra * (1.0 + r2 * (a1 + r2 * (a2 + r2 * a3))) - rd[active]
        dg = 1.0 + r2 * (3.0 * a1 + r2 * (5.0 * a2 + r2 * 7.0 * a3))
        step = g / dg
        r[active] = ra - step
        active = active[~(step * step < UNDISTORT_TOLERANCE)]
    scale = np.where(rd > 1e-300, r / rd, 1.0)
    return xd * scale, yd * scale


def _undistort_pinhole(
    d: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """2D Newton on the pinhole model from the first-order start (as lens_numba)."""
    d0, d1, d2, d3, d4 = d.T
    rd2 = xd * xd + yd * yd
    first_order = 1.0 / (1.0 + rd2 * (d0 + rd2 * (d1 + rd2 * d4)))
    x, y = xd * first_order, yd * first_order
    active = np.arange(xd.size)
    for _ in range(UNDISTORT_MAX_ITERATIONS):
        if active.size == 0:
            break
        xa, ya = x[active], y[active]
        k0, k1, p1, p2, k2 = d0[active], d1[active], d2[active], d3[active], d4[active]
        r2 = xa * xa + ya * ya
        radial = 1.0 + r2 * (k0 + r2 * (k1 + r2 * k2))
        d_radial = k0 + r2 * (2.0 * k1 + 3.0 * k2 * r2)
        fx = xa * radial + 2.0 * p1 * xa * ya + p2 * (r2 + 2.0 * xa * xa) - xd[active]
        fy = ya * radial + p1 * (r2 + 2.0 * ya * ya) + 2.0 * p2 * xa * ya - yd[active]
        j11 = radial + 2.0 * xa * xa * d_radial + 2.0 * p1 * ya + 6.0 * p2 * xa
        j12 = 2.0 * xa * ya * d_radial + 2.0 * p1 * xa + 2.0 * p2 * ya
        j22 = radial + 2.0 * ya * ya * d_radial + 6.0 * p1 * ya + 2.0 * p2 * xa
        det = j11 * j22 - j12 * j12
        dx = (j22 * fx - j12 * fy) / det
        dy = (j11 * fy - j12 * fx) / det
        x[active], y[active] = xa - dx, ya - dy
        singular = det == 0.0
        x[active[singular]] = np.nan
        y[active[singular]] = np.nan
        active = active[~singular & ~(dx * dx + dy * dy < UNDISTORT_TOLERANCE)]
    return x, y


def _undistort_fisheye(
    d: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Newton on theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)."""
    k1, k2, k3, k4 = d[:, 0], d[:, 1], d[:, 2], d[:, 3]
    theta_d = np.hypot(xd, yd)
    theta = theta_d.copy()
    active = np.arange(xd.size)
    for _ in range(UNDISTORT_MAX_ITERATIONS):
        if active.size == 0:
            break
        t = theta[active]
        t2 = t * t
        a1, a2, a3, a4 = k1[active], k2[active], k3[active], k4[active]
        f = t * (1.0 + t2 * (a1 + t2 * (a2 + t2 * (a3 + t2 * a4)))) - theta_d[active]
        df = 1.0 + t2 * (3.0 * a1 + t2 * (5.0 * a2 + t2 * (7.0 * a3 + t2 * 9.0 * a4)))
        step = f / df
        theta[active] = t - step
        active = active[~(step * step < UNDISTORT_TOLERANCE)]
    scale = np.where(theta_d > 1e-12, np.tan(theta) / theta_d, 1.0)
    return xd * scale, yd * scale


def _check_views(cam: np.ndarray, values: np.ndarray, what: str) -> None:
    if values.ndim < 1 or values.shape[-1] != cam.shape[0]:
        raise ValueError(
            f"{what} must have the {cam.shape[0]} views on their last axis, got shape {values.shape}"
        )


def project(cam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(..., 3) world points -> (..., V, 2) distorted pixels in every view."""
    p = to_camera(cam, points[..., None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
        d0, d1, d2, d3, d4 = (cam[:, COL_DIST + i] for i in range(5))
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d0 + r2 * (d1 + r2 * d4))
        xd = x * radial + 2.0 * d2 * x * y + d3 * (r2 + 2.0 * x * x)
        yd = y * radial + d2 * (r2 + 2.0 * y * y) + 2.0 * d3 * x * y
        fisheye = cam[:, COL_FISHEYE] != 0.0
        if fisheye.any():
            r = np.hypot(x, y)
            theta = np.arctan(r)
            t2 = theta * theta
            theta_d = theta * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3))))
            scale = np.where(r > 1e-12, theta_d / r, 1.0)
            xd = np.where(fisheye, x * scale, xd)
            yd = np.where(fisheye, y * scale, yd)
    u = cam[:, COL_FX] * xd + cam[:, COL_SKEW] * yd + cam[:, COL_CX]
    return np.stack([u, cam[:, COL_FY] * yd + cam[:, COL_CY]], axis=-1)


def to_camera(cam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(..., 3) world points (broadcasting against V) -> (..., V, 3) camera coordinates."""
    x0, x1, x2 = points[..., 0], points[..., 1], points[..., 2]
    p0 = cam[:, 0] * x0 + cam[:, 1] * x1 + cam[:, 2] * x2 + cam[:, COL_T]
    p1 = cam[:, 3] * x0 + cam[:, 4] * x1 + cam[:, 5] * x2 + cam[:, COL_T + 1]
    p2 = cam[:, 6] * x0 + cam[:, 7] * x1 + cam[:, 8] * x2 + cam[:, COL_T + 2]
    return np.stack([p0, p1, p2], axis=-1)


def pixel_jacobian(cam: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(..., V) undistorted normalised x, y -> (..., V, 2, 2) d(distorted px)/d(x, y).

    The Jacobian of ``Camera.distort`` at each point, every view at once.
    """
    _check_views(cam, x, "normalised points")
    d0, d1, d2, d3, d4 = (cam[:, COL_DIST + i] for i in range(5))
    # Pinhole: x_d = x radial(r2) + tangential terms.
    r2 = x * x + y * y
    radial = 1.0 + r2 * (d0 + r2 * (d1 + r2 * d4))
    d_radial = d0 + r2 * (2.0 * d1 + 3.0 * d4 * r2)  # d(radial)/d(r2)
    j11 = radial + 2.0 * x * x * d_radial + 2.0 * d2 * y + 6.0 * d3 * x
    j12 = 2.0 * x * y * d_radial + 2.0 * d2 * x + 2.0 * d3 * y
    j22 = radial + 2.0 * y * y * d_radial + 6.0 * d2 * y + 2.0 * d3 * x
    fisheye = cam[:, COL_FISHEYE] != 0.0
    if fisheye.any():
        # Fisheye: x_d = xy s(r) with s = theta_d / r, so d/dxy = s I + s'(r) xy xy^T / r.
        r = np.hypot(x, y)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3))))
        d_theta_d = 1.0 + t2 * (3.0 * d0 + t2 * (5.0 * d1 + t2 * (7.0 * d2 + t2 * 9.0 * d3)))
        near_axis = r < 1e-9
        safe_r = np.where(near_axis, 1.0, r)
        scale = np.where(near_axis, 1.0, theta_d / safe_r)
        d_scale = np.where(near_axis, 0.0, (d_theta_d / (1.0 + r * r) - scale) / safe_r)
        w = d_scale / safe_r
        j11 = np.where(fisheye, scale + w * x * x, j11)
        j12 = np.where(fisheye, w * x * y, j12)
        j22 = np.where(fisheye, scale + w * y * y, j22)
    # Pixels = [[fx, skew], [0, fy]] @ distorted + centre.
    fx, fy, skew = cam[:, COL_FX], cam[:, COL_FY], cam[:, COL_SKEW]
    out = np.empty((*x.shape, 2, 2))
    out[..., 0, 0] = fx * j11 + skew * j12
    out[..., 0, 1] = fx * j12 + skew * j22
    out[..., 1, 0] = fy * j12
    out[..., 1, 1] = fy * j22
    return out
