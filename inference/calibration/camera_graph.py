"""Initial camera poses from pairwise board relations over the camera graph.

Cameras are nodes; two cameras are joined by as many edges as board views they saw
together. A maximum spanning tree (weight: shared views) from the root camera chains
relative poses outward; each edge's relative pose is a robust average over its shared
views. Cameras the tree cannot reach are named, never silently left out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from inference.calibration.projection import compose, invert

Pose = tuple[np.ndarray, np.ndarray]
# Candidates further than this from the medoid rotation are outliers of an edge.
EDGE_OUTLIER_DEG = 3.0
MIN_SHARED_VIEWS = 1


class DisconnectedCamerasError(ValueError):
    """Some cameras share no board view (directly or through others) with the root camera."""


def rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """(...,) rotation angles (degrees) of (..., 3, 3) rotation matrices."""
    trace = np.trace(r, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def average_rotations(rotations: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of (K, 3, 3) rotations (the nearest rotation to their sum)."""
    u, _, vt = np.linalg.svd(rotations.sum(axis=0))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def robust_mean_pose(rotations: np.ndarray, translations: np.ndarray) -> Pose:
    """A relative pose from (K, 3, 3) and (K, 3) candidates: medoid rotation, then the mean of
    the rotations and the median of the translations within ``EDGE_OUTLIER_DEG`` of it."""
    if rotations.shape[0] > 2:
        relative = np.einsum("aji,bjk->abik", rotations, rotations)  # R_a^T R_b
        spread = rotation_angle_deg(relative).sum(axis=1)
        medoid = rotations[int(np.argmin(spread))]
        close = rotation_angle_deg(np.einsum("ji,ajk->aik", medoid, rotations)) < EDGE_OUTLIER_DEG
    else:
        close = np.ones(rotations.shape[0], dtype=bool)
    return average_rotations(rotations[close]), np.median(translations[close], axis=0)


def spanning_tree(weights: np.ndarray, root: int) -> dict[int, int]:
    """{child: parent} of the maximum spanning tree of a (C, C) weight matrix (Prim's), from ``root``."""
    c = weights.shape[0]
    parent: dict[int, int] = {}
    in_tree = np.zeros(c, dtype=bool)
    in_tree[root] = True
    best = np.where(weights[root] >= MIN_SHARED_VIEWS, weights[root], -1).astype(np.float64)
    best_from = np.full(c, root)
    best[root] = -1
    while True:
        candidates = np.where(~in_tree, best, -1)
        nxt = int(np.argmax(candidates))
        if candidates[nxt] < MIN_SHARED_VIEWS:
            break
        parent[nxt] = int(best_from[nxt])
        in_tree[nxt] = True
        better = (~in_tree) & (weights[nxt] > best)
        best[better] = weights[nxt][better]
        best_from[better] = nxt
    return parent


def initial_camera_poses(
    camera_names: Sequence[str],
    board_in_camera: dict[tuple[int, int], Pose],
    n_views: int,
    root: int = 0,
) -> list[Pose]:
    """World-to-camera poses (world = the root camera's frame) of every camera.

    ``board_in_camera[(camera, view)]`` is the board-to-camera pose of each observation.
    Raises :class:`DisconnectedCamerasError` naming every camera the graph cannot reach.
    """
    c = len(camera_names)
    seen = np.zeros((c, n_views), dtype=np.int64)
    for cam, view in board_in_camera:
        seen[cam, view] = 1
    weights = seen @ seen.T
    np.fill_diagonal(weights, 0)
    parent = spanning_tree(weights, root)
    reached = {root, *parent}
    missing = [camera_names[i] for i in range(c) if i not in reached]
    if missing:
        no_views = [n for n in missing if seen[camera_names.index(n)].sum() == 0]
        detail = f"; {', '.join(map(repr, no_views))} saw no board at all" if no_views else ""
        raise DisconnectedCamerasError(
            f"camera(s) {', '.join(map(repr, missing))} share no board view, directly or through "
            f"other cameras, with {camera_names[root]!r}{detail}; expected every camera connected "
            "(record views that each of them sees together with a calibrated neighbour)"
        )
    poses: dict[int, Pose] = {root: (np.eye(3), np.zeros(3))}
    # Chain outward in the order the tree was grown, so a parent is placed before its child.
    for child, par in parent.items():
        shared = np.flatnonzero(seen[child] & seen[par])
        rs, ts = [], []
        for v in shared:
            r_cb, t_cb = board_in_camera[(child, int(v))]
            r_pb, t_pb = board_in_camera[(par, int(v))]
            r, t = compose(r_cb, t_cb, *invert(r_pb, t_pb))  # parent camera -> child camera
            rs.append(r)
            ts.append(t)
        rel = robust_mean_pose(np.array(rs), np.array(ts))
        poses[child] = compose(*rel, *poses[par])
    return [poses[i] for i in range(c)]
