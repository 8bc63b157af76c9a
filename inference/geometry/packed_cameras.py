"""Cameras packed into one float64 array, a row per view, for the batched lens maths.

The single layout and the single set of undistortion constants behind both
implementations of :class:`~inference.geometry.camera.Camera`'s lens equations over many
views: the compiled :mod:`inference.geometry.lens_numba` (triangulation kernel) and the
vectorised :mod:`inference.geometry.lens_numpy` (NumPy triangulation path, refinement).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from inference.geometry.camera import Camera

# Columns of the packed per-view camera array (float64, (V, N_CAMERA_COLUMNS)).
COL_R = 0  # 9 entries, R row-major
COL_T = 9  # 3 entries
COL_FX, COL_FY, COL_CX, COL_CY, COL_SKEW = 12, 13, 14, 15, 16
COL_DIST = 17  # 5 entries: pinhole k1 k2 p1 p2 k3, or fisheye k1 k2 k3 k4 0
COL_FISHEYE = 22
COL_FOCAL = 23  # mean focal length, px
COL_CENTER = 24  # 3 entries, optical centre in world coordinates
COL_WIDTH, COL_HEIGHT = 27, 28  # image size, px
N_CAMERA_COLUMNS = 29

# Newton undistortion (both implementations): from the first-order inverse, iterate
# until the squared step (normalised units) is under the tolerance, at most this often.
UNDISTORT_MAX_ITERATIONS = 20
UNDISTORT_TOLERANCE = 1e-14


def pack_camera_array(cameras: Iterable[Camera]) -> np.ndarray:
    """(V, N_CAMERA_COLUMNS) read-only array of ``cameras``, in their order."""
    cams = list(cameras)
    packed = np.zeros((len(cams), N_CAMERA_COLUMNS), dtype=np.float64)
    for row, cam in zip(packed, cams, strict=True):
        row[COL_R : COL_R + 9] = cam.rotation.reshape(9)
        row[COL_T : COL_T + 3] = cam.tvec
        k = cam.matrix
        row[[COL_FX, COL_FY, COL_CX, COL_CY, COL_SKEW]] = k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1]
        row[COL_DIST : COL_DIST + cam.distortion.size] = cam.distortion
        row[COL_FISHEYE] = 1.0 if cam.fisheye else 0.0
        row[COL_FOCAL] = cam.focal
        row[COL_CENTER : COL_CENTER + 3] = cam.center
        row[[COL_WIDTH, COL_HEIGHT]] = cam.size
    packed.setflags(write=False)
    return packed
