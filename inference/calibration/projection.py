"""Batched projection with per-row poses and lenses: the residual maths of bundle adjustment.

The equations are those of :class:`inference.geometry.Camera` (OpenCV pinhole k1 k2 p1 p2
k3, fisheye k1..k4), written so that every row of a (M, ...) array carries its own
rotation, translation and intrinsics; tests hold them to ``Camera.project``.
"""

from __future__ import annotations

import numpy as np

from inference.geometry import Camera

# Intrinsics packed per camera: fx fy cx cy d0..d4 (pinhole k1 k2 p1 p2 k3; fisheye k1..k4, 0).
N_INTRINSICS = 9


def rotate(rvec: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M, 3) Rodrigues vectors applied to (M, 3) points (Rodrigues' formula, row-wise)."""
    theta = np.linalg.norm(rvec, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(theta > 1e-12, rvec / theta, 0.0)
    cos, sin = np.cos(theta), np.sin(theta)
    cross = np.cross(k, points)
    dot = np.sum(k * points, axis=1, keepdims=True)
    return points * cos + cross * sin + k * dot * (1.0 - cos)


def pack_intrinsics(camera: Camera) -> np.ndarray:
    """(N_INTRINSICS,) fx fy cx cy and five distortion slots of ``camera``."""
    k = camera.matrix
    d = np.zeros(5)
    d[: camera.distortion.size] = camera.distortion
    return np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2], *d])


def distort_rows(
    intrinsics: np.ndarray, fisheye: np.ndarray, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """(M, 2) pixels of (M,) normalised x, y with per-row (M, 9) intrinsics and (M,) fisheye flags."""
    fx, fy, cx, cy = intrinsics[:, 0], intrinsics[:, 1], intrinsics[:, 2], intrinsics[:, 3]
    d = intrinsics[:, 4:9]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (d[:, 0] + r2 * (d[:, 1] + r2 * d[:, 4]))
    xd = x * radial + 2.0 * d[:, 2] * x * y + d[:, 3] * (r2 + 2.0 * x * x)
    yd = y * radial + d[:, 2] * (r2 + 2.0 * y * y) + 2.0 * d[:, 3] * x * y
    if np.any(fisheye):
        f = fisheye
        r = np.sqrt(r2[f])
        theta = np.arctan(r)
        t2 = theta * theta
        df = d[f]
        theta_d = theta * (
            1.0 + t2 * (df[:, 0] + t2 * (df[:, 1] + t2 * (df[:, 2] + t2 * df[:, 3])))
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r > 1e-12, theta_d / r, 1.0)
        xd[f] = x[f] * scale
        yd[f] = y[f] * scale
    return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)


def project_rows(
    cam_rvec: np.ndarray,
    cam_tvec: np.ndarray,
    intrinsics: np.ndarray,
    fisheye: np.ndarray,
    world: np.ndarray,
) -> np.ndarray:
    """(M, 2) pixels of (M, 3) world points through per-row world-to-camera poses and lenses."""
    cam = rotate(cam_rvec, world) + cam_tvec
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = cam[:, 0] / z, cam[:, 1] / z
    # A point behind the camera gets a huge but finite residual, so the robust loss (not
    # NaN) deals with it while the solver walks back.
    behind = ~(z > 1e-6)
    x[behind], y[behind] = 1e3, 1e3
    return distort_rows(intrinsics, fisheye, x, y)


def compose(
    r_a: np.ndarray, t_a: np.ndarray, r_b: np.ndarray, t_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of x -> A(B(x)) for rotation matrices and translations."""
    return r_a @ r_b, r_a @ t_b + t_a


def invert(r: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of the inverse rigid motion."""
    return r.T, -r.T @ t


def project_camera_points(
    cam_points: np.ndarray, intrinsics: np.ndarray, fisheye: np.ndarray
) -> np.ndarray:
    """(M, 2) pixels of (M, 3) points already in each row's camera frame."""
    z = cam_points[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = cam_points[:, 0] / z, cam_points[:, 1] / z
    behind = ~(z > 1e-6)  # see project_rows
    x[behind], y[behind] = 1e3, 1e3
    return distort_rows(intrinsics, fisheye, x, y)


def projection_jacobian(
    cam_points: np.ndarray, intrinsics: np.ndarray, fisheye: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels and their analytic derivatives for points in each row's camera frame.

    Returns (pixels (M, 2), d pixel / d camera point (M, 2, 3), d pixel / d intrinsics
    (M, 2, N_INTRINSICS) in :func:`pack_intrinsics` order). A point behind its camera
    gets the finite stand-in pixel of :func:`project_rows` and zero derivatives.
    """
    m = cam_points.shape[0]
    z = cam_points[:, 2]
    behind = ~(z > 1e-6)
    z_safe = np.where(behind, 1.0, z)
    x, y = cam_points[:, 0] / z_safe, cam_points[:, 1] / z_safe
    x[behind], y[behind] = 1e3, 1e3
    fx, fy = intrinsics[:, 0], intrinsics[:, 1]
    d = intrinsics[:, 4:9]
    r2 = x * x + y * y
    # d (xd, yd) / d (x, y) and d (xd, yd) / d distortion slots, pinhole first.
    radial = 1.0 + r2 * (d[:, 0] + r2 * (d[:, 1] + r2 * d[:, 4]))
    radial_d = d[:, 0] + r2 * (2.0 * d[:, 1] + 3.0 * r2 * d[:, 4])
    xd = x * radial + 2.0 * d[:, 2] * x * y + d[:, 3] * (r2 + 2.0 * x * x)
    yd = y * radial + d[:, 2] * (r2 + 2.0 * y * y) + 2.0 * d[:, 3] * x * y
    cross = 2.0 * x * y * radial_d + 2.0 * d[:, 2] * x + 2.0 * d[:, 3] * y
    dxd_dx = radial + 2.0 * x * x * radial_d + 2.0 * d[:, 2] * y + 6.0 * d[:, 3] * x
    dyd_dy = radial + 2.0 * y * y * radial_d + 6.0 * d[:, 2] * y + 2.0 * d[:, 3] * x
    dxd_dy, dyd_dx = cross, cross.copy()
    dist_x = np.stack([x * r2, x * r2 * r2, 2.0 * x * y, r2 + 2.0 * x * x, x * r2**3], axis=1)
    dist_y = np.stack([y * r2, y * r2 * r2, r2 + 2.0 * y * y, 2.0 * x * y, y * r2**3], axis=1)
    if np.any(fisheye):
        f = fisheye
        xf, yf, df = x[f], y[f], d[f]
        r = np.sqrt(r2[f])
        theta = np.arctan(r)
        t2 = theta * theta
        poly = 1.0 + t2 * (df[:, 0] + t2 * (df[:, 1] + t2 * (df[:, 2] + t2 * df[:, 3])))
        poly_d = 1.0 + t2 * (3 * df[:, 0] + t2 * (5 * df[:, 1] + t2 * (7 * df[:, 2] + t2 * 9 * df[:, 3])))
        small = r < 1e-9
        r_safe = np.where(small, 1.0, r)
        scale = np.where(small, 1.0, theta * poly / r_safe)
        # q = (d scale / d r) / r, finite as r -> 0 (scale is even in r); 0 there.
        q = np.where(small, 0.0, (poly_d / (1.0 + r2[f]) - scale) / (r_safe * r_safe))
        xd[f], yd[f] = xf * scale, yf * scale
        dxd_dx[f] = scale + xf * xf * q
        dyd_dy[f] = scale + yf * yf * q
        dxd_dy[f] = dyd_dx[f] = xf * yf * q
        ratio = np.where(small, 1.0, theta / r_safe)  # theta^(2k+1) / r = ratio * theta^2k
        powers = ratio[:, None] * t2[:, None] ** np.arange(1, 5)[None, :]
        dist_x[f] = np.concatenate([xf[:, None] * powers, np.zeros((xf.size, 1))], axis=1)
        dist_y[f] = np.concatenate([yf[:, None] * powers, np.zeros((yf.size, 1))], axis=1)
    pixels = np.stack([fx * xd + intrinsics[:, 2], fy * yd + intrinsics[:, 3]], axis=-1)
    # Chain through x = X / Z, y = Y / Z.
    inv_z = 1.0 / z_safe
    d_pixel_d_xy = np.empty((m, 2, 2))
    d_pixel_d_xy[:, 0, 0], d_pixel_d_xy[:, 0, 1] = fx * dxd_dx, fx * dxd_dy
    d_pixel_d_xy[:, 1, 0], d_pixel_d_xy[:, 1, 1] = fy * dyd_dx, fy * dyd_dy
    d_point = np.empty((m, 2, 3))
    d_point[:, :, 0] = d_pixel_d_xy[:, :, 0] * inv_z[:, None]
    d_point[:, :, 1] = d_pixel_d_xy[:, :, 1] * inv_z[:, None]
    d_point[:, :, 2] = -(d_pixel_d_xy[:, :, 0] * x[:, None] + d_pixel_d_xy[:, :, 1] * y[:, None]) * inv_z[:, None]
    d_intr = np.zeros((m, 2, N_INTRINSICS))
    d_intr[:, 0, 0], d_intr[:, 1, 1] = xd, yd
    d_intr[:, 0, 2], d_intr[:, 1, 3] = 1.0, 1.0
    d_intr[:, 0, 4:] = fx[:, None] * dist_x
    d_intr[:, 1, 4:] = fy[:, None] * dist_y
    d_point[behind] = 0.0
    d_intr[behind] = 0.0
    return pixels, d_point, d_intr
