"""Extrinsics of a rig from board views seen by several cameras at once.

1. Each observation's board-to-camera pose by planar PnP (intrinsics known).
2. Camera poses chained over the camera graph's maximum spanning tree
   (:mod:`inference.calibration.camera_graph`); disconnected cameras are an error.
3. Each board view placed in the world from the camera that saw most of it.
4. Sparse bundle adjustment of every camera and board pose, robust loss
   (:mod:`inference.calibration.bundle_adjustment`).

The world is the root camera's frame, metric (the board's squares set the scale); move it
into the studio frame with :mod:`inference.calibration.studio_frame`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.calibration.board import Board
from inference.calibration.bundle_adjustment import bundle_adjust, pose_to_vectors
from inference.calibration.camera_graph import initial_camera_poses
from inference.calibration.observations import MAX_PNP_RMS_PX, ObservationSet, board_pose
from inference.calibration.projection import compose, invert
from inference.geometry import Camera, rodrigues_to_matrix

# SciPy's solver (the baseline) stops the lens pass early: see calibrate_extrinsics.
SCIPY_INTRINSICS_REFINE_EVALUATIONS = 8


@dataclass(frozen=True)
class ExtrinsicsResult:
    """A calibrated rig and how well it fits its board views."""

    cameras: tuple[Camera, ...]
    view_names: tuple[str, ...]
    board_rvecs: np.ndarray  # (V, 3) board-to-world
    board_tvecs: np.ndarray  # (V, 3)
    camera_rms_px: np.ndarray  # (C,) RMS reprojection error over each camera's corners
    camera_views: np.ndarray  # (C,) board views each camera saw
    shared_views: np.ndarray  # (C, C) views each pair saw together
    rms_px: float
    dropped: tuple[tuple[str, str, str], ...]  # (camera, view, reason)
    iterations: int
    seconds: float

    def board_pose(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) board-to-world of the view named ``view``."""
        if view not in self.view_names:
            raise ValueError(
                f"no board view named {view!r}; the views are {', '.join(map(repr, self.view_names[:8]))}{' ...' if len(self.view_names) > 8 else ''}"
            )
        i = self.view_names.index(view)
        return rodrigues_to_matrix(self.board_rvecs[i]), self.board_tvecs[i].copy()


def per_camera_rms(n_cameras: int, cam_index: np.ndarray, residuals: np.ndarray) -> np.ndarray:
    """(C,) RMS of (P, 2) residuals grouped by camera; NaN for a camera with none."""
    sq = np.sum(residuals**2, axis=1)
    total = np.bincount(cam_index, weights=sq, minlength=n_cameras)
    count = np.bincount(cam_index, minlength=n_cameras)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(total / count)


def calibrate_extrinsics(
    intrinsics: Sequence[Camera],
    board: Board,
    observations: ObservationSet,
    *,
    root: int = 0,
    refine_intrinsics: bool = False,
    solver: str = "schur",
) -> ExtrinsicsResult:
    """Poses of every camera (world = camera ``root``'s frame) from shared board views.

    ``intrinsics`` are the cameras in ``observations.camera_names`` order (poses ignored).
    ``solver`` is :func:`~inference.calibration.bundle_adjustment.bundle_adjust`'s
    (``"scipy"``: the previous solver, for comparison).
    """
    started = time.perf_counter()
    names = observations.camera_names
    cams = list(intrinsics)
    if [c.name for c in cams] != list(names):
        raise ValueError(
            f"intrinsics are for cameras {[c.name for c in cams]}, the observations for {list(names)}"
        )
    pnp: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    n_corners: dict[tuple[int, int], int] = {}
    dropped: list[tuple[str, str, str]] = []
    kept = []
    for o in observations.observations:
        r, t, rms = board_pose(cams[o.camera], board, o.detection)
        if rms > MAX_PNP_RMS_PX:
            dropped.append(
                (
                    names[o.camera],
                    observations.view_names[o.view],
                    f"board pose fit rms {rms:.1f} px > {MAX_PNP_RMS_PX} px",
                )
            )
            continue
        pnp[(o.camera, o.view)] = (r, t)
        n_corners[(o.camera, o.view)] = o.detection.ids.size
        kept.append(o)
    n_views = len(observations.view_names)
    poses = initial_camera_poses(list(names), pnp, n_views, root)
    posed = [
        Camera(c.name, c.size, c.matrix, c.distortion, pose_to_vectors(*p)[0], p[1], c.fisheye)
        for c, p in zip(cams, poses, strict=True)
    ]

    best: dict[int, tuple[int, int]] = {}
    for (cam, view), n in n_corners.items():
        if view not in best or n > best[view][1]:
            best[view] = (cam, n)
    board_r = np.zeros((n_views, 3))
    board_t = np.zeros((n_views, 3))
    for view, (cam, _) in best.items():
        r_cw, t_cw = poses[cam]
        r_wb, t_wb = compose(*invert(r_cw, t_cw), *pnp[(cam, view)])
        board_r[view], board_t[view] = pose_to_vectors(r_wb, t_wb)
    unseen = np.array([v not in best for v in range(n_views)])

    subset = ObservationSet(names, observations.view_names, tuple(kept))
    cam_index, view_index, local, pixels = subset.flat(board)
    common = {"fixed_camera": root, "fixed_views": unseen, "solver": solver}
    result = bundle_adjust(posed, board_r, board_t, cam_index, view_index, local, pixels, **common)
    if refine_intrinsics:
        # Then the lenses are freed, from converged poses. The principal point and the
        # rotation trade off along a shallow valley: the reduced camera system's direct
        # solve converges there in about 8 steps, where SciPy's LSMR crawls (running it
        # to convergence costs ten times as long for the last few 1/100 px), so SciPy's
        # lens pass is stopped after a few steps, as it always was.
        limit = {"max_nfev": SCIPY_INTRINSICS_REFINE_EVALUATIONS} if solver == "scipy" else {}
        result = bundle_adjust(
            list(result.cameras), result.view_rvecs, result.view_tvecs, cam_index, view_index, local, pixels,
            refine_intrinsics=True, **limit, **common,
        )
    rms = per_camera_rms(len(names), cam_index, result.residuals_px)
    return ExtrinsicsResult(
        cameras=result.cameras,
        view_names=observations.view_names,
        board_rvecs=result.view_rvecs,
        board_tvecs=result.view_tvecs,
        camera_rms_px=rms,
        camera_views=subset.views_per_camera(),
        shared_views=subset.shared_views(),
        rms_px=float(np.sqrt(np.mean(np.sum(result.residuals_px**2, axis=1)))),
        dropped=tuple(dropped),
        iterations=result.iterations,
        seconds=time.perf_counter() - started,
    )
