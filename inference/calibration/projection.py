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
