"""A rig's lens models applied to every view at once, for per-frame hot paths.

:class:`~inference.geometry.camera.Camera` is the authority on the lens model; this
module evaluates the same equations (OpenCV pinhole k1 k2 p1 p2 [k3], fisheye k1..k4)
with per-view coefficient arrays broadcast over a leading view axis, so that a frame
of 62 views costs one set of array operations instead of 62. Tests hold it to
``Camera.undistort`` and to finite differences of ``Camera.distort``.
"""

from __future__ import annotations

import numpy as np

from inference.geometry.camera import UNDISTORT_ITERATIONS
from inference.geometry.rig import Rig


class RigLenses:
    """Undistortion and the lens Jacobian of every camera of ``rig``, view axis first."""

    def __init__(self, rig: Rig) -> None:
        cameras = list(rig)
        self.n_views = len(cameras)
        self._fisheye = np.array([c.fisheye for c in cameras])
        matrices = np.stack([c.matrix for c in cameras])
        self._fx, self._fy = matrices[:, 0, 0], matrices[:, 1, 1]
        self._skew, self._cx, self._cy = matrices[:, 0, 1], matrices[:, 0, 2], matrices[:, 1, 2]
        # Pinhole k1 k2 p1 p2 k3 (k3 = 0 when absent); fisheye k1..k4 in the first four.
        coefficients = np.zeros((self.n_views, 5))
        for v, camera in enumerate(cameras):
            coefficients[v, : camera.distortion.size] = camera.distortion
        self._coefficients = coefficients

    def _per_view(self, values: np.ndarray, ndim: int) -> np.ndarray:
        return values.reshape((self.n_views,) + (1,) * (ndim - 1))

    def _split(self, ndim: int) -> list[np.ndarray]:
        return [self._per_view(self._coefficients[:, i], ndim) for i in range(5)]

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(V, ..., 2) distorted pixels -> (V, ..., 2) undistorted normalised coordinates."""
        pixels = np.asarray(pixels, dtype=np.float64)
        if pixels.ndim < 2 or pixels.shape[0] != self.n_views or pixels.shape[-1] != 2:
            raise ValueError(f"pixels must have shape ({self.n_views}, ..., 2), got {pixels.shape}")
        ndim = pixels.ndim - 1
        yd = (pixels[..., 1] - self._per_view(self._cy, ndim)) / self._per_view(self._fy, ndim)
        xd = (pixels[..., 0] - self._per_view(self._cx, ndim) - self._per_view(self._skew, ndim) * yd) / (
            self._per_view(self._fx, ndim)
        )
        out = np.empty_like(pixels)
        pinhole = ~self._fisheye
        if pinhole.any():
            out[pinhole] = self._undistort_pinhole(xd[pinhole], yd[pinhole], pinhole)
        if self._fisheye.any():
            out[self._fisheye] = self._undistort_fisheye(xd[self._fisheye], yd[self._fisheye], self._fisheye)
        return out

    def _undistort_pinhole(self, xd: np.ndarray, yd: np.ndarray, views: np.ndarray) -> np.ndarray:
        shape = (int(views.sum()),) + (1,) * (xd.ndim - 1)
        k1, k2, p1, p2, k3 = (self._coefficients[views, i].reshape(shape) for i in range(5))
        x, y = xd.copy(), yd.copy()
        # Camera._undistort_pinhole's Newton iteration, every view at once.
        for _ in range(UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            j11 = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j12
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = x - (j22 * fx - j12 * fy) / det, y - (j11 * fy - j12 * fx) / det
        return np.stack([x, y], axis=-1)

    def _undistort_fisheye(self, xd: np.ndarray, yd: np.ndarray, views: np.ndarray) -> np.ndarray:
        shape = (int(views.sum()),) + (1,) * (xd.ndim - 1)
        k1, k2, k3, k4 = (self._coefficients[views, i].reshape(shape) for i in range(4))
        theta_d = np.hypot(xd, yd)
        theta = theta_d.copy()
        for _ in range(UNDISTORT_ITERATIONS):
            t2 = theta * theta
            f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
            with np.errstate(divide="ignore", invalid="ignore"):
                theta = theta - f / df
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(theta_d > 1e-12, np.tan(theta) / theta_d, 1.0)
        return np.stack([xd * scale, yd * scale], axis=-1)

    def pixel_jacobian(self, normalised: np.ndarray) -> np.ndarray:
        """(V, ..., 2) undistorted normalised points -> (V, ..., 2, 2) d(distorted px)/d(normalised)."""
        normalised = np.asarray(normalised, dtype=np.float64)
        if normalised.ndim < 2 or normalised.shape[0] != self.n_views or normalised.shape[-1] != 2:
            raise ValueError(f"normalised must have shape ({self.n_views}, ..., 2), got {normalised.shape}")
        x, y = normalised[..., 0], normalised[..., 1]
        ndim = x.ndim
        d = np.empty((*x.shape, 2, 2))
        pinhole = ~self._fisheye
        if pinhole.any():
            d[pinhole] = self._pinhole_jacobian(x[pinhole], y[pinhole], pinhole)
        if self._fisheye.any():
            d[self._fisheye] = self._fisheye_jacobian(x[self._fisheye], y[self._fisheye], self._fisheye)
        # Pixels = [[fx, skew], [0, fy]] @ distorted + centre.
        fx, fy, skew = (self._per_view(a, ndim) for a in (self._fx, self._fy, self._skew))
        out = np.empty_like(d)
        out[..., 0, :] = fx[..., None] * d[..., 0, :] + skew[..., None] * d[..., 1, :]
        out[..., 1, :] = fy[..., None] * d[..., 1, :]
        return out

    def _pinhole_jacobian(self, x: np.ndarray, y: np.ndarray, views: np.ndarray) -> np.ndarray:
        shape = (int(views.sum()),) + (1,) * (x.ndim - 1)
        k1, k2, p1, p2, k3 = (self._coefficients[views, i].reshape(shape) for i in range(5))
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        j11 = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
        j12 = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
        j22 = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
        return np.stack([np.stack([j11, j12], axis=-1), np.stack([j12, j22], axis=-1)], axis=-2)

    def _fisheye_jacobian(self, x: np.ndarray, y: np.ndarray, views: np.ndarray) -> np.ndarray:
        shape = (int(views.sum()),) + (1,) * (x.ndim - 1)
        k1, k2, k3, k4 = (self._coefficients[views, i].reshape(shape) for i in range(4))
        r = np.hypot(x, y)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        d_theta_d = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        near_axis = r < 1e-9
        safe_r = np.where(near_axis, 1.0, r)
        scale = np.where(near_axis, 1.0, theta_d / safe_r)
        # distorted = xy * s(r): d/dxy = s I + s'(r) xy xy^T / r.
        d_scale = np.where(near_axis, 0.0, (d_theta_d / (1.0 + r * r) - scale) / safe_r)
        w = d_scale / safe_r
        j11, j12, j22 = scale + w * x * x, w * x * y, scale + w * y * y
        return np.stack([np.stack([j11, j12], axis=-1), np.stack([j12, j22], axis=-1)], axis=-2)
