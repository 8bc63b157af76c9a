"""Left/right swap resolution for symmetric landmarks.

2D detectors on uniform macaque fur confuse left and right limbs: a view may label the
left hand "right_hand" and the right hand "left_hand". Triangulation first fits every
landmark robustly (the swapped views are outliers to the consensus of the others), then,
for each symmetric pair (right, left) and each view, compares the two labellings against
the consensus points::

    keep = rho(X_right, p_right) + rho(X_left, p_left)
    swap = rho(X_right, p_left)  + rho(X_left, p_right)

where ``rho`` is the squared reprojection error in the undistorted, normalised image
(an angle), truncated at the inlier threshold (a missing detection costs the threshold). A view is relabelled
where ``swap < keep``, and both landmarks of the pair are refit on the relabelled views.
The numba kernel does the same per frame (``ransac_numba.triangulate_frames``).
"""

from __future__ import annotations

import numpy as np

from inference.geometry.lens_numpy import to_camera
from inference.geometry.skeleton import Skeleton

NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


def swap_pairs_for(skeleton: Skeleton | None, n_landmarks: int) -> np.ndarray:
    """(S, 2) (right, left) landmark pairs of ``skeleton`` to resolve; S = 0 for None."""
    if skeleton is None:
        return NO_PAIRS
    if not isinstance(skeleton, Skeleton):
        raise ValueError(f"skeleton must be a Skeleton or None, got {type(skeleton).__name__}")
    if n_landmarks != skeleton.n_landmarks:
        raise ValueError(
            f"points2d has {n_landmarks} landmarks (axis -2), but skeleton {skeleton.name!r} has "
            f"{skeleton.n_landmarks}; pass the detector's skeleton, or skeleton=None to leave "
            "left/right labels as detected"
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
    """(F, V) squared normalised residual of (F, 3) points, truncated at ``t2`` (radians²)."""
    p0, p1, p2 = np.moveaxis(to_camera(cam, points[:, None, :]), -1, 0)  # each (F, V)
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = p0 / p2 - xs
        ey = p1 / p2 - ys
        squared = np.minimum(ex * ex + ey * ey, t2)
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
    values: np.ndarray, swapped: np.ndarray, skeleton: Skeleton | None
) -> np.ndarray:
    """Relabel per-view arrays the way triangulation did.

    ``swapped`` is a result's (..., V, J) mask (True on both landmarks of a pair that was
    exchanged in a view); ``values`` starts with the same axes and may have more, e.g.
    points2d (F, V, J, 2) or confidence (F, V, J). Returns a copy in which every
    exchanged (view, landmark) holds its symmetric partner's value; ``skeleton`` is the
    one whose pairs were resolved (None: nothing was exchanged).
    """
    values = np.asarray(values)
    if values.shape[: swapped.ndim] != swapped.shape:
        raise ValueError(
            f"values of shape {values.shape} must start with the swap mask's shape {swapped.shape}"
        )
    identity = np.arange(swapped.shape[-1])
    if skeleton is None or swapped.shape[-1] != skeleton.n_landmarks:
        if swapped.any():
            raise ValueError(
                "swapped marks exchanged labels, so the skeleton whose pairs were resolved is needed"
            )
        return values.copy()
    permutation = skeleton.swap_permutation
    index = np.where(swapped, permutation, identity)
    index = index.reshape(index.shape + (1,) * (values.ndim - swapped.ndim))
    return np.take_along_axis(values, np.broadcast_to(index, values.shape), axis=swapped.ndim - 1)
