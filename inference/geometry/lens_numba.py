"""Compiled lens maths for the triangulation kernel: undistortion and projection.

The same equations as :class:`inference.geometry.camera.Camera` (OpenCV pinhole with
k1 k2 p1 p2 [k3], and fisheye k1..k4), on the packed per-view arrays of
:mod:`inference.geometry.packed_cameras` (whose Newton constants it shares with the NumPy
twin, :mod:`inference.geometry.lens_numpy`), written for speed: per landmark, all views
are undistorted at once so that the Newton steps run as SIMD lanes. Kept apart from the
NumPy module because numba compiles it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from inference.geometry.numba_cache import CACHE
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

# Reassociating float sums lets LLVM vectorise the per-view loops (SIMD over views); it
# changes results only in their last bits, so the NumPy path still agrees to rounding.
# error_model="numpy" (on every kernel): float division by zero gives inf/NaN instead of
# a raising branch, which also keeps the loops vectorisable.
SIMD = {"reassoc", "contract"}


@nb.njit(cache=CACHE, error_model="numpy")
def undistort_point(cam: np.ndarray, v: int, u_px: float, v_px: float) -> tuple[float, float]:
    """Distorted pixel -> undistorted normalised coordinates (Camera.undistort's maths).

    Radial-only pinhole lenses (p1 = p2 = 0, the common case) solve the 1D equation
    r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6) for r; otherwise 2D Newton. Both start from
    the first-order inverse x_d / (1 + k1 r_d^2 + k2 r_d^4 + k3 r_d^6), which saves
    about two Newton steps.
    """
    yd = (v_px - cam[v, COL_CY]) / cam[v, COL_FY]
    xd = (u_px - cam[v, COL_CX] - cam[v, COL_SKEW] * yd) / cam[v, COL_FX]
    d0 = cam[v, COL_DIST]
    d1 = cam[v, COL_DIST + 1]
    d2 = cam[v, COL_DIST + 2]
    d3 = cam[v, COL_DIST + 3]
    d4 = cam[v, COL_DIST + 4]
    if cam[v, COL_FISHEYE] != 0.0:
        theta_d = math.hypot(xd, yd)
        theta = theta_d
        for _ in range(UNDISTORT_MAX_ITERATIONS):
            t2 = theta * theta
            f = theta * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3)))) - theta_d
            df = 1.0 + t2 * (3.0 * d0 + t2 * (5.0 * d1 + t2 * (7.0 * d2 + t2 * 9.0 * d3)))
            step = f / df
            theta -= step
            if step * step < UNDISTORT_TOLERANCE:
                break
        if theta_d > 1e-12:
            scale = math.tan(theta) / theta_d
            return xd * scale, yd * scale
        return xd, yd
    if d0 == 0.0 and d1 == 0.0 and d2 == 0.0 and d3 == 0.0 and d4 == 0.0:
        return xd, yd
    rd2 = xd * xd + yd * yd
    first_order = 1.0 / (1.0 + rd2 * (d0 + rd2 * (d1 + rd2 * d4)))
    if d2 == 0.0 and d3 == 0.0:
        rd = math.sqrt(rd2)
        r = rd * first_order
        for _ in range(UNDISTORT_MAX_ITERATIONS):
            r2 = r * r
            g = r * (1.0 + r2 * (d0 + r2 * (d1 + r2 * d4))) - rd
            dg = 1.0 + r2 * (3.0 * d0 + r2 * (5.0 * d1 + r2 * 7.0 * d4))
            if dg == 0.0:
                return math.nan, math.nan
            step = g / dg
            r -= step
            if step * step < UNDISTORT_TOLERANCE:
                break
        if rd > 1e-300:
            scale = r / rd
            return xd * scale, yd * scale
        return xd, yd
    x = xd * first_order
    y = yd * first_order
    for _ in range(UNDISTORT_MAX_ITERATIONS):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d0 + r2 * (d1 + r2 * d4))
        d_radial = d0 + r2 * (2.0 * d1 + 3.0 * d4 * r2)
        fx = x * radial + 2.0 * d2 * x * y + d3 * (r2 + 2.0 * x * x) - xd
        fy = y * radial + d2 * (r2 + 2.0 * y * y) + 2.0 * d3 * x * y - yd
        j11 = radial + 2.0 * x * x * d_radial + 2.0 * d2 * y + 6.0 * d3 * x
        j12 = 2.0 * x * y * d_radial + 2.0 * d2 * x + 2.0 * d3 * y
        j22 = radial + 2.0 * y * y * d_radial + 6.0 * d2 * y + 2.0 * d3 * x
        det = j11 * j22 - j12 * j12
        if det == 0.0:
            return math.nan, math.nan
        dx = (j22 * fx - j12 * fy) / det
        dy = (j11 * fy - j12 * fx) / det
        x -= dx
        y -= dy
        if dx * dx + dy * dy < UNDISTORT_TOLERANCE:
            break
    return x, y


# Newton steps done for all views of a landmark at once (independent, so they run as
# SIMD lanes); from the first-order start, 3 steps reach ~1e-16 on lenses like the
# studio's, and a point whose last step was not tiny goes on in the careful scalar path.
BATCHED_NEWTON_STEPS = 3


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def undistort_row(
    cols: np.ndarray,
    cam: np.ndarray,
    radial_only: np.ndarray,
    u_px: np.ndarray,
    v_px: np.ndarray,
    out_x: np.ndarray,
    out_y: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """Undistort one landmark's detections in every view (NaN in, NaN out).

    ``u_px``/``v_px`` (V,) distorted pixels, already NaN outside the image margin;
    ``radial_only`` (V,) marks pinhole views without tangential terms, done here by 1D
    Newton on the radius; the others, and unconverged points, use ``undistort_point``.
    """
    rd = scratch[0]
    r = scratch[1]
    last_step = scratch[2]
    n = u_px.shape[0]
    for v in range(n):
        yd = (v_px[v] - cols[COL_CY, v]) / cols[COL_FY, v]
        xd = (u_px[v] - cols[COL_CX, v] - cols[COL_SKEW, v] * yd) / cols[COL_FX, v]
        out_x[v] = xd
        out_y[v] = yd
        rd2 = xd * xd + yd * yd
        rd[v] = math.sqrt(rd2)
        r[v] = rd[v] / (
            1.0
            + rd2
            * (cols[COL_DIST, v] + rd2 * (cols[COL_DIST + 1, v] + rd2 * cols[COL_DIST + 4, v]))
        )
    for _ in range(BATCHED_NEWTON_STEPS):
        for v in range(n):
            r2 = r[v] * r[v]
            g = (
                r[v]
                * (
                    1.0
                    + r2
                    * (
                        cols[COL_DIST, v]
                        + r2 * (cols[COL_DIST + 1, v] + r2 * cols[COL_DIST + 4, v])
                    )
                )
                - rd[v]
            )
            dg = 1.0 + r2 * (
                3.0 * cols[COL_DIST, v]
                + r2 * (5.0 * cols[COL_DIST + 1, v] + r2 * 7.0 * cols[COL_DIST + 4, v])
            )
            last_step[v] = g / dg
            r[v] -= last_step[v]
    for v in range(n):
        if not (radial_only[v] and last_step[v] * last_step[v] < UNDISTORT_TOLERANCE):
            if math.isfinite(u_px[v]) and math.isfinite(v_px[v]):
                out_x[v], out_y[v] = undistort_point(cam, v, u_px[v], v_px[v])
        elif rd[v] > 1e-300:
            scale = r[v] / rd[v]
            out_x[v] *= scale
            out_y[v] *= scale


@nb.njit(cache=CACHE, error_model="numpy")
def project_point(cam: np.ndarray, v: int, p0: float, p1: float, p2: float) -> tuple[float, float]:
    """Camera coordinates -> distorted pixels (Camera.distort's maths)."""
    x = p0 / p2
    y = p1 / p2
    d0 = cam[v, COL_DIST]
    d1 = cam[v, COL_DIST + 1]
    d2 = cam[v, COL_DIST + 2]
    d3 = cam[v, COL_DIST + 3]
    if cam[v, COL_FISHEYE] != 0.0:
        r = math.hypot(x, y)
        theta = math.atan(r)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3))))
        scale = theta_d / r if r > 1e-12 else 1.0
        xd = x * scale
        yd = y * scale
    else:
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d0 + r2 * (d1 + r2 * cam[v, COL_DIST + 4]))
        xd = x * radial + 2.0 * d2 * x * y + d3 * (r2 + 2.0 * x * x)
        yd = y * radial + d2 * (r2 + 2.0 * y * y) + 2.0 * d3 * x * y
    u = cam[v, COL_FX] * xd + cam[v, COL_SKEW] * yd + cam[v, COL_CX]
    return u, cam[v, COL_FY] * yd + cam[v, COL_CY]


@nb.njit(cache=CACHE, error_model="numpy")
def to_camera(cam: np.ndarray, v: int, x: np.ndarray) -> tuple[float, float, float]:
    p0 = cam[v, 0] * x[0] + cam[v, 1] * x[1] + cam[v, 2] * x[2] + cam[v, COL_T]
    p1 = cam[v, 3] * x[0] + cam[v, 4] * x[1] + cam[v, 5] * x[2] + cam[v, COL_T + 1]
    p2 = cam[v, 6] * x[0] + cam[v, 7] * x[1] + cam[v, 8] * x[2] + cam[v, COL_T + 2]
    return p0, p1, p2


@nb.njit(cache=CACHE, fastmath=SIMD, error_model="numpy")
def pixel_error_sum(
    cols: np.ndarray,
    cam: np.ndarray,
    radial_only: np.ndarray,
    all_radial: bool,
    point: np.ndarray,
    mask: np.ndarray,
    u_obs: np.ndarray,
    v_obs: np.ndarray,
) -> float:
    """Sum over the masked views of the distorted-pixel distance from ``point``'s projection."""
    q0, q1, q2 = point[0], point[1], point[2]
    total = 0.0
    if all_radial:  # SIMD over views: the pinhole model without tangential terms
        for v in range(mask.shape[0]):
            p0 = cols[0, v] * q0 + cols[1, v] * q1 + cols[2, v] * q2 + cols[COL_T, v]
            p1 = cols[3, v] * q0 + cols[4, v] * q1 + cols[5, v] * q2 + cols[COL_T + 1, v]
            p2 = cols[6, v] * q0 + cols[7, v] * q1 + cols[8, v] * q2 + cols[COL_T + 2, v]
            x = p0 / p2
            y = p1 / p2
            r2 = x * x + y * y
            radial = 1.0 + r2 * (
                cols[COL_DIST, v] + r2 * (cols[COL_DIST + 1, v] + r2 * cols[COL_DIST + 4, v])
            )
            du = (
                cols[COL_FX, v] * x * radial
                + cols[COL_SKEW, v] * y * radial
                + cols[COL_CX, v]
                - u_obs[v]
            )
            dv = cols[COL_FY, v] * y * radial + cols[COL_CY, v] - v_obs[v]
            distance = math.sqrt(du * du + dv * dv)
            total += distance if mask[v] else 0.0
        return total
    for v in range(mask.shape[0]):
        if mask[v]:
            p0, p1, p2 = to_camera(cam, v, point)
            u, w = project_point(cam, v, p0, p1, p2)
            total += math.hypot(u - u_obs[v], w - v_obs[v])
    return total
