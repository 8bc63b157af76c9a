"""Left/right swap resolution for symmetric landmarks.

2D detectors on uniform macaque fur confuse left and right limbs: a view may label the
left hand "right_hand" and the right hand "left_hand". Triangulation first fits every
landmark robustly (the swapped views are outliers to the consensus of the others), then,
for each symmetric pair (right, left) and each view, compares the two labellings against
the consensus points::

    keep = rho(X_right, p_right) + rho(X_left, p_left)
    swap = rho(X_right, p_left)  + rho(X_left, p_right)

where ``rho`` is the squared reprojection error in (undistorted) pixels, truncated at
the inlier threshold (a missing detection costs the threshold). A view is relabelled
where ``swap < keep``, and both landmarks of the pair are refit on the relabelled views.
The numba kernel does the same per frame (``ransac_numba.triangulate_frames``).
"""

from __future__ import annotations

import numpy as np

from inference.geometry.lens_numpy import to_camera
from inference.geometry.packed_cameras import COL_FOCAL
from inference.geometry.skeleton import MACAQUE, Skeleton

NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


def swap_pairs_for(
    n_landmarks: int, swap_symmetric: bool | None, skeleton: Skeleton = MACAQUE
) -> np.ndarray:
    """(S, 2) (right, left) landmark pairs to resolve; S = 0 when swaps are off.

    ``swap_symmetric=None`` means: on when the landmarks are the skeleton's (J = 13 for
    MACAQUE), off otherwise.
    """
    if swap_symmetric is not None and not isinstance(swap_symmetric, bool | np.bool_):
        raise ValueError(f"swap_symmetric must be True, False or None, got {swap_symmetric!r}")
    matches = n_landmarks == skeleton.n_landmarks
    if swap_symmetric is None:
        swap_symmetric = matches
    if not swap_symmetric:
        return NO_PAIRS
    if not matches:
        raise ValueError(
            f"swap_symmetric=True needs the {skeleton.n_landmarks} landmarks of the skeleton, "
            f"got {n_landmarks}"
        )
    return np.array(skeleton.symmetric_pairs, dtype=np.int64).reshape(-1, 2)


def truncated_residual(
    cam: np.ndarray,
    points: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    usable: np.ndarray,
    t2: float,
) -> np.ndarray:
    """(F, V) squared undistorted-pixel residual of (F, 3) points, truncated at ``t2``."""
    p0, p1, p2 = np.moveaxis(to_camera(cam, points[:, None, :]), -1, 0)  # each (F, V)
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = p0 / p2 - xs
        ey = p1 / p2 - ys
        squared = np.minimum((ex * ex + ey * ey) * cam[:, COL_FOCAL] ** 2, t2)
    return np.where(usable & (p2 > 0.0), squared, t2)


def choose_swaps(
    cam: np.ndarray,
    right_points: np.ndarray,
    left_points: np.ndarray,
    right_views: tuple[np.ndarray, np.ndarray, np.ndarray],
    left_views: tuple[np.ndarray, np.ndarray, np.ndarray],
    t2: float,
) -> np.ndarray:
    """(F, V) True where a view's pair fits the consensus better with its labels exchanged.

    ``right_points``/``left_points`` are (F, 3); each ``*_views`` is (x, y, usable), each
    (F, V), the undistorted detections as labelled.
    """
    keep = truncated_residual(cam, right_points, *right_views, t2) + truncated_residual(
        cam, left_points, *left_views, t2
    )
    swap = truncated_residual(cam, right_points, *left_views, t2) + truncated_residual(
        cam, left_points, *right_views, t2
    )
    return swap < keep


def apply_swaps(
    values: np.ndarray, swapped: np.ndarray, skeleton: Skeleton = MACAQUE
) -> np.ndarray:
    """Relabel per-view arrays the way triangulation did.

    ``swapped`` is a result's (..., V, J) mask (True on both landmarks of a pair that was
    exchanged in a view); ``values`` starts with the same axes and may have more, e.g.
    points2d (F, V, J, 2) or confidence (F, V, J). Returns a copy in which every
    exchanged (view, landmark) holds its symmetric partner's value.
    """
    values = np.asarray(values)
    if values.shape[: swapped.ndim] != swapped.shape:
        raise ValueError(
            f"values of shape {values.shape} must start with the swap mask's shape {swapped.shape}"
        )
    identity = np.arange(swapped.shape[-1])
    permutation = (
        skeleton.swap_permutation if swapped.shape[-1] == skeleton.n_landmarks else identity
    )
    index = np.where(swapped, permutation, identity)
    index = index.reshape(index.shape + (1,) * (values.ndim - swapped.ndim))
    return np.take_along_axis(values, np.broadcast_to(index, values.shape), axis=swapped.ndim - 1)
