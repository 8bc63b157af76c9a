"""The morning check: re-test a calibration on fresh board views and name bumped cameras.

Board poses are fitted to the fresh views with every camera held at its calibration;
then each camera's pose is re-fitted alone to those board poses. A camera whose re-fitted
pose moved more than the operator's thresholds (or whose residual is too large) fails;
board poses are then re-fitted without the failed cameras, so one bumped camera cannot
drag the boards and make its neighbours look bumped too.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.calibration.board import Board
from inference.calibration.bundle_adjustment import bundle_adjust, pose_to_vectors
from inference.calibration.camera_graph import rotation_angle_deg
from inference.calibration.extrinsics import per_camera_rms
from inference.calibration.observations import ObservationSet, board_pose
from inference.calibration.projection import compose, invert, pack_intrinsics, project_rows, rotate
from inference.geometry import Camera


@dataclass(frozen=True)
class CheckThresholds:
    """What the operator accepts; a camera beyond any of them fails."""

    max_rms_px: float = 1.0
    max_move_mm: float = 3.0
    max_turn_deg: float = 0.15
    min_views: int = 3

    def __post_init__(self) -> None:
        for name in ("max_rms_px", "max_move_mm", "max_turn_deg"):
            value = getattr(self, name)
            if not (value > 0 and np.isfinite(value)):
                raise ValueError(f"threshold {name} must be a finite number > 0, got {value!r}")
        if self.min_views < 1:
            raise ValueError(f"threshold min_views must be >= 1, got {self.min_views}")


class Verdict(enum.Enum):
    PASS = "PASS"
    FAIL = "FAIL"


@dataclass(frozen=True)
class CameraCheck:
    name: str
    views: int
    rms_px: float  # under the existing calibration
    move_mm: float  # how far the re-fitted optical centre is from the calibrated one
    turn_deg: float  # the re-fitted rotation's angle from the calibrated one
    verdict: Verdict
    reasons: tuple[str, ...]


@dataclass(frozen=True)
class CheckResult:
    cameras: tuple[CameraCheck, ...]
    thresholds: CheckThresholds

    @property
    def passed(self) -> bool:
        return all(c.verdict is Verdict.PASS for c in self.cameras)

    @property
    def failed(self) -> tuple[CameraCheck, ...]:
        return tuple(c for c in self.cameras if c.verdict is Verdict.FAIL)


def _fit_boards(
    cameras: list[Camera], board: Board, observations: ObservationSet, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rvecs, tvecs, seen) board-to-world of every view from the cameras where ``use``."""
    n_views = len(observations.view_names)
    best: dict[int, tuple[int, int]] = {}
    kept = []
    for k, o in enumerate(observations.observations):
        if not use[o.camera]:
            continue
        kept.append(o)
        if o.view not in best or o.detection.ids.size > best[o.view][1]:
            best[o.view] = (k, o.detection.ids.size)
    rvecs, tvecs = np.zeros((n_views, 3)), np.zeros((n_views, 3))
    for view, (k, _) in best.items():
        o = observations.observations[k]
        cam = cameras[o.camera]
        r_cb, t_cb, _ = board_pose(cam, board, o.detection)
        rvecs[view], tvecs[view] = pose_to_vectors(
            *compose(*invert(cam.rotation, cam.tvec), r_cb, t_cb)
        )
    seen = np.array([v in best for v in range(n_views)])
    subset = ObservationSet(observations.camera_names, observations.view_names, tuple(kept))
    ci, vi, local, px = subset.flat(board)
    fitted = bundle_adjust(
        cameras,
        rvecs,
        tvecs,
        ci,
        vi,
        local,
        px,
        fixed_camera=None,
        fixed_cameras=np.ones(len(cameras), bool),
        fixed_views=~seen,
    )
    return fitted.view_rvecs, fitted.view_tvecs, seen


def check_calibration(
    cameras: Sequence[Camera],
    board: Board,
    observations: ObservationSet,
    thresholds: CheckThresholds | None = None,
) -> CheckResult:
    """Per-camera PASS/FAIL of ``cameras`` (in ``observations.camera_names`` order) on fresh views."""
    thresholds = thresholds or CheckThresholds()
    cams = list(cameras)
    if [c.name for c in cams] != list(observations.camera_names):
        raise ValueError("cameras and observations name different cameras")
    n = len(cams)
    views = observations.views_per_camera()
    use = views >= thresholds.min_views
    if use.sum() < 2:
        raise ValueError(
            f"the check needs at least 2 cameras with {thresholds.min_views} or more board views, "
            f"got {int(use.sum())}"
        )
    ci_all, vi_all, local_all, px_all = observations.flat(board)
    for _ in range(2):
        board_r, board_t, seen = _fit_boards(cams, board, observations, use)
        # Each camera alone against the fixed boards: one block-diagonal solve for all.
        usable = seen[vi_all]
        refit = bundle_adjust(
            cams,
            board_r,
            board_t,
            ci_all[usable],
            vi_all[usable],
            local_all[usable],
            px_all[usable],
            fixed_camera=None,
            fixed_cameras=views < thresholds.min_views,
            fixed_views=np.ones(len(seen), bool),
        )
        world = rotate(board_r[vi_all[usable]], local_all[usable]) + board_t[vi_all[usable]]
        ci = ci_all[usable]
        intr = np.stack([pack_intrinsics(c) for c in cams])[ci]
        fisheye = np.array([c.fisheye for c in cams])[ci]
        proj = project_rows(
            np.stack([c.rvec for c in cams])[ci],
            np.stack([c.tvec for c in cams])[ci],
            intr,
            fisheye,
            world,
        )
        rms = per_camera_rms(n, ci, proj - px_all[usable])
        move = np.array(
            [
                np.linalg.norm(a.center - b.center) * 1000.0
                for a, b in zip(refit.cameras, cams, strict=True)
            ]
        )
        turn = np.array(
            [
                float(rotation_angle_deg(a.rotation @ b.rotation.T))
                for a, b in zip(refit.cameras, cams, strict=True)
            ]
        )
        bumped = (move > thresholds.max_move_mm) | (turn > thresholds.max_turn_deg)
        new_use = use & ~bumped
        if np.array_equal(new_use, use) or new_use.sum() < 2:
            break
        use = new_use
    results = []
    for i, c in enumerate(cams):
        reasons = []
        if views[i] < thresholds.min_views:
            reasons.append(
                f"seen in {views[i]} board views, expected at least {thresholds.min_views}"
            )
        else:
            if rms[i] > thresholds.max_rms_px:
                reasons.append(f"rms {rms[i]:.2f} px > {thresholds.max_rms_px:g} px")
            if move[i] > thresholds.max_move_mm:
                reasons.append(f"moved {move[i]:.1f} mm > {thresholds.max_move_mm:g} mm")
            if turn[i] > thresholds.max_turn_deg:
                reasons.append(f"turned {turn[i]:.2f} deg > {thresholds.max_turn_deg:g} deg")
        verdict = Verdict.FAIL if reasons else Verdict.PASS
        results.append(
            CameraCheck(
                c.name,
                int(views[i]),
                float(rms[i]),
                float(move[i]),
                float(turn[i]),
                verdict,
                tuple(reasons),
            )
        )
    return CheckResult(tuple(results), thresholds)
