"""Moving a calibration into the studio frame: from a board on the floor or three marked points.

The studio frame (``inference.geometry.studio_rig``): ``z`` up, the floor at ``z = 0``.
A similarity ``X_new = s R X_old + t`` is applied to every camera pose.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from inference.geometry import Camera, matrix_to_rodrigues

# A board lying face up on the floor has its z axis (into the board) pointing down:
# studio x = board x, studio y = -board y, studio z = -board z.
FLOOR_BOARD_TO_STUDIO = np.diag([1.0, -1.0, -1.0])


def transform_cameras(
    cameras: Sequence[Camera], rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0
) -> list[Camera]:
    """Cameras re-expressed in the frame ``X_new = scale * rotation @ X_old + translation``."""
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    out = []
    for c in cameras:
        r_new = c.rotation @ rotation.T
        t_new = scale * c.tvec - r_new @ translation
        out.append(
            Camera(
                c.name, c.size, c.matrix, c.distortion, matrix_to_rodrigues(r_new), t_new, c.fisheye
            )
        )
    return out


def frame_from_floor_board(
    board_rotation: np.ndarray, board_translation: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) taking old-world points into the studio frame whose origin is the floor board's
    origin corner, x along its columns, z up."""
    # studio = F * board_local = F * R_b^T (X - t_b)
    rotation = FLOOR_BOARD_TO_STUDIO @ board_rotation.T
    return rotation, -rotation @ board_translation


def frame_from_points(
    origin: np.ndarray, x_point: np.ndarray, xy_point: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) into the frame with ``origin`` at 0, ``x_point`` on +x and ``xy_point`` in the
    z = 0 plane on the +y side (three marks on the floor make z point up)."""
    origin, x_point, xy_point = (
        np.asarray(p, dtype=np.float64).reshape(3) for p in (origin, x_point, xy_point)
    )
    x = x_point - origin
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("studio frame: the x-axis point coincides with the origin")
    x /= np.linalg.norm(x)
    z = np.cross(x, xy_point - origin)
    if (
        np.linalg.norm(z) < 1e-6 * np.linalg.norm(xy_point - origin)
        or np.linalg.norm(xy_point - origin) < 1e-6
    ):
        raise ValueError(
            "studio frame: the three points are in one line; expected a third point off the x axis"
        )
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    rotation = np.stack([x, y, z])
    return rotation, -rotation @ origin


def triangulate_marks(cameras: Sequence[Camera], pixels: dict[str, np.ndarray]) -> np.ndarray:
    """(3,) the point whose distorted pixels in the named cameras are ``pixels`` (DLT)."""
    by_name = {c.name: c for c in cameras}
    unknown = sorted(set(pixels) - set(by_name))
    if unknown:
        raise ValueError(f"marked point: unknown camera(s) {', '.join(map(repr, unknown))}")
    if len(pixels) < 2:
        raise ValueError(f"a marked point needs pixels in at least 2 cameras, got {len(pixels)}")
    rows = []
    for name, uv in pixels.items():
        cam = by_name[name]
        x, y = cam.undistort(np.asarray(uv, dtype=np.float64).reshape(2))
        p = cam.extrinsics
        rows += [x * p[2] - p[0], y * p[2] - p[1]]
    _, _, vt = np.linalg.svd(np.array(rows))
    h = vt[-1]
    return h[:3] / h[3]
