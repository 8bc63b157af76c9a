"""One calibrated camera: OpenCV pinhole or fisheye intrinsics and a world-to-camera pose.

Conventions (those of OpenCV, aniposelib and Pose2Sim): ``x_cam = R @ X + t`` with ``R``
given as a Rodrigues vector; pixel coordinates have their origin at the centre of the
top-left pixel; units are metres. Every function takes any number of points in the
leading axes (``(..., 3)`` or ``(..., 2)``) and is vectorised; NaN propagates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PINHOLE_DISTORTION_SIZES = (4, 5)
FISHEYE_DISTORTION_SIZE = 4
# Newton iterations for undistortion; converged to ~1e-12 on real lenses after 6-8.
UNDISTORT_ITERATIONS = 12
# Larger than any focal length in pixels, distance in metres or millimetres, or lens
# coefficient a real calibration holds; a bigger number is a corrupt file, whose arithmetic
# would overflow or lose all precision (a rotation of 1e300 rad has no angle left).
MAX_MAGNITUDE = 1e9


def rodrigues_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) from a Rodrigues vector (3,)."""
    rvec = np.asarray(rvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-15:
        return np.eye(3)
    k = rvec / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def matrix_to_rodrigues(rotation: np.ndarray) -> np.ndarray:
    """Rodrigues vector (3,) from a rotation matrix (3, 3)."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    cos_theta = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    if theta < 1e-12:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # Near 180 degrees the antisymmetric part vanishes: take the axis from R + I.
        b = (r + np.eye(3)) / 2.0
        axis = b[int(np.argmax(np.diag(b)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / (2.0 * np.sin(theta)) * theta


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera.

    ``size`` is (width, height) in pixels; ``matrix`` the 3x3 intrinsics; ``distortion``
    k1 k2 p1 p2 [k3] for pinhole or k1..k4 for fisheye; ``rvec``/``tvec`` the
    world-to-camera Rodrigues rotation and translation (metres).
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    distortion: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    fisheye: bool = False
    rotation: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        matrix = np.array(self.matrix, dtype=np.float64)
        dist = np.array(self.distortion, dtype=np.float64).reshape(-1)
        rvec = np.array(self.rvec, dtype=np.float64).reshape(-1)
        tvec = np.array(self.tvec, dtype=np.float64).reshape(-1)
        where = f"camera {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"camera name must be a non-empty string, got {self.name!r}")
        if len(self.size) != 2 or min(self.size) <= 0:
            raise ValueError(f"{where}: size must be [width, height] > 0, got {self.size!r}")
        if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
            raise ValueError(f"{where}: matrix must be a finite 3x3 array, got shape {matrix.shape}")
        if matrix[1, 0] != 0.0 or not np.array_equal(matrix[2], [0.0, 0.0, 1.0]):
            raise ValueError(
                f"{where}: matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows "
                f"{matrix[1].tolist()} and {matrix[2].tolist()}"
            )
        if matrix[0, 0] <= 0 or matrix[1, 1] <= 0:
            raise ValueError(f"{where}: focal lengths must be > 0, got fx={matrix[0, 0]}, fy={matrix[1, 1]}")
        expected = (FISHEYE_DISTORTION_SIZE,) if self.fisheye else PINHOLE_DISTORTION_SIZES
        if dist.size not in expected or not np.all(np.isfinite(dist)):
            model = "fisheye" if self.fisheye else "pinhole"
            raise ValueError(
                f"{where}: {model} distortion takes {' or '.join(map(str, expected))} finite "
                f"coefficients, got {dist.size}"
            )
        for key, value in (("rotation", rvec), ("translation", tvec)):
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: {key} must be 3 finite numbers, got shape {value.shape}")
        for key, value in (("matrix", matrix), ("distortion", dist), ("rotation", rvec), ("translation", tvec)):
            if np.abs(value).max() > MAX_MAGNITUDE:
                raise ValueError(
                    f"{where}: {key} holds {np.abs(value).max():g}, beyond any real calibration "
                    f"(at most {MAX_MAGNITUDE:g} in magnitude)"
                )
        width, height = (round(float(s)) for s in self.size)
        for name, value in (
            ("size", (width, height)),
            ("matrix", matrix),
            ("distortion", dist),
            ("rvec", rvec),
            ("tvec", tvec),
            ("rotation", rodrigues_to_matrix(rvec)),
        ):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    # -- derived quantities -------------------------------------------------------------

    @property
    def focal(self) -> float:
        """Mean focal length in pixels (converts pixel thresholds to normalised units)."""
        return float((self.matrix[0, 0] + self.matrix[1, 1]) / 2.0)

    @property
    def center(self) -> np.ndarray:
        """Optical centre in world coordinates (3,)."""
        return -self.rotation.T @ self.tvec

    @property
    def extrinsics(self) -> np.ndarray:
        """World to normalised camera coordinates, [R | t] (3, 4)."""
        return np.hstack([self.rotation, self.tvec[:, None]])

    @property
    def projection_matrix(self) -> np.ndarray:
        """World to homogeneous undistorted pixels, K [R | t] (3, 4)."""
        return self.matrix @ self.extrinsics

    # -- projection ---------------------------------------------------------------------

    def world_to_camera(self, points3d: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3) camera coordinates."""
        points3d = np.asarray(points3d, dtype=np.float64)
        return points3d @ self.rotation.T + self.tvec

    def project(self, points3d: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) distorted pixels; NaN behind the camera."""
        cam = self.world_to_camera(points3d)
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            normalised = cam[..., :2] / z[..., None]
        normalised[~(z > 0)] = np.nan
        return self.distort(normalised)

    def distort(self, normalised: np.ndarray) -> np.ndarray:
        """(..., 2) undistorted normalised coordinates -> (..., 2) distorted pixels."""
        xy = np.asarray(normalised, dtype=np.float64)
        distorted = self._distort_fisheye(xy) if self.fisheye else self._distort_pinhole(xy)
        k = self.matrix
        u = k[0, 0] * distorted[..., 0] + k[0, 1] * distorted[..., 1] + k[0, 2]
        v = k[1, 1] * distorted[..., 1] + k[1, 2]
        return np.stack([u, v], axis=-1)

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) distorted pixels -> (..., 2) undistorted normalised coordinates."""
        uv = np.asarray(pixels, dtype=np.float64)
        k = self.matrix
        yd = (uv[..., 1] - k[1, 2]) / k[1, 1]
        xd = (uv[..., 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        distorted = np.stack([xd, yd], axis=-1)
        if self.fisheye:
            return self._undistort_fisheye(distorted)
        return self._undistort_pinhole(distorted)

    # -- pinhole model: x_d = x (1 + k1 r2 + k2 r4 + k3 r6) + tangential ------------------

    def _pinhole_coefficients(self) -> tuple[float, float, float, float, float]:
        d = self.distortion
        k3 = float(d[4]) if d.size == 5 else 0.0
        return float(d[0]), float(d[1]), float(d[2]), float(d[3]), k3

    def _distort_pinhole(self, xy: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3 = self._pinhole_coefficients()
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _undistort_pinhole(self, distorted: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3 = self._pinhole_coefficients()
        if k1 == k2 == p1 == p2 == k3 == 0.0:
            return distorted.copy()
        xd, yd = distorted[..., 0], distorted[..., 1]
        x, y = xd.copy(), yd.copy()
        # Newton on f(x, y) = distort(x, y) - (xd, yd) with the analytic 2x2 Jacobian.
        for _ in range(UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d(radial)/d(r2)
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            j11 = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
            j21 = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j21
            with np.errstate(divide="ignore", invalid="ignore"):
                x = x - (j22 * fx - j12 * fy) / det
                y = y - (j11 * fy - j21 * fx) / det
        return np.stack([x, y], axis=-1)

    # -- fisheye model: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8) ---------------

    def _distort_fisheye(self, xy: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = (float(c) for c in self.distortion)
        r = np.hypot(xy[..., 0], xy[..., 1])
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r > 1e-12, theta_d / r, 1.0)
        return xy * scale[..., None]

    def _undistort_fisheye(self, distorted: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = (float(c) for c in self.distortion)
        theta_d = np.hypot(distorted[..., 0], distorted[..., 1])
        theta = theta_d.copy()
        for _ in range(UNDISTORT_ITERATIONS):
            t2 = theta * theta
            f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
            with np.errstate(divide="ignore", invalid="ignore"):
                theta = theta - f / df
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(theta_d > 1e-12, np.tan(theta) / theta_d, 1.0)
        return distorted * scale[..., None]

    # -- construction helpers -----------------------------------------------------------

    @classmethod
    def look_at(
        cls,
        name: str,
        position: np.ndarray,
        target: np.ndarray,
        *,
        size: tuple[int, int],
        matrix: np.ndarray,
        distortion: np.ndarray,
        fisheye: bool = False,
        up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    ) -> Camera:
        """A camera at ``position`` whose optical axis points at ``target``.

        The image's y axis points as close to world ``-up`` as the view allows, so that
        "up" in the studio is up in the picture.
        """
        position = np.asarray(position, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - position
        norm = np.linalg.norm(forward)
        if norm == 0:
            raise ValueError(f"camera {name!r}: target equals position {position.tolist()}")
        forward /= norm
        up_v = np.asarray(up, dtype=np.float64)
        right = np.cross(forward, up_v)
        if np.linalg.norm(right) < 1e-9:  # looking straight up or down
            right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])  # rows: camera x, y, z in world
        tvec = -rotation @ position
        return cls(
            name=name,
            size=size,
            matrix=matrix,
            distortion=distortion,
            rvec=matrix_to_rodrigues(rotation),
            tvec=tvec,
            fisheye=fisheye,
        )

    def with_name(self, name: str) -> Camera:
        return Camera(
            name, self.size, self.matrix, self.distortion, self.rvec, self.tvec, self.fisheye
        )
