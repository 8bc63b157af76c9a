"""The morning check: re-test a calibration on fresh board views and name bumped cameras.

Leave one out: for each camera, the boards it saw are placed from the *other* cameras
(held at their calibration), and that camera's pose is re-fitted alone to them. A camera
whose re-fitted pose moved more than the operator's thresholds (or whose residual under
the old calibration is too large) fails. A second round places the boards without every
camera the first round failed, so one bumped camera cannot drag the boards and make its
neighbours look bumped too.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.calibration.board import Board
from inference.calibration.camera_graph import rotation_angle_deg
from inference.calibration.observations import ObservationSet, board_pose
from inference.calibration.projection import compose, invert, pack_intrinsics, project_rows, rotate
from inference.geometry import Camera

# A board seen by one camera alone has a poorly known depth and, far or oblique, a planar
# pose ambiguity: only boards placed by at least this many cameras judge another camera.
MIN_PLACING_CAMERAS = 2
# With fewer cameras a view than this, each camera is judged against boards the others
# placed (leave one out: exact, but one board fit per camera); with more, against boards
# all placed together once, where a camera's own pull on a board is 1/n of its error.
LEAVE_ONE_OUT_BELOW = 6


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
    cameras: list[Camera],
    board: Board,
    observations: ObservationSet,
    use: np.ndarray,
    views: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rvecs, tvecs, placed) board-to-world of the views where ``views`` (mask), from the
    observations of the cameras where ``use``, every camera held fixed."""
    from inference.calibration.bundle_adjustment import (  # scipy: only when a check runs
        bundle_adjust,
        pose_to_vectors,
    )
    n_views = len(observations.view_names)
    placing = np.zeros(n_views, dtype=np.int64)
    for o in observations.observations:
        if use[o.camera] and views[o.view]:
            placing[o.view] += 1
    best: dict[int, tuple[int, int]] = {}
    kept = []
    for k, o in enumerate(observations.observations):
        if not (use[o.camera] and views[o.view] and placing[o.view] >= MIN_PLACING_CAMERAS):
            continue
        kept.append(o)
        if o.view not in best or o.detection.ids.size > best[o.view][1]:
            best[o.view] = (k, o.detection.ids.size)
    rvecs, tvecs = np.zeros((n_views, 3)), np.zeros((n_views, 3))
    placed = np.zeros(n_views, dtype=bool)
    if not kept:
        return rvecs, tvecs, placed
    for view, (k, _) in best.items():
        o = observations.observations[k]
        cam = cameras[o.camera]
        r_cb, t_cb, _ = board_pose(cam, board, o.detection)
        r_wb, t_wb = compose(*invert(cam.rotation, cam.tvec), r_cb, t_cb)
        rvecs[view], tvecs[view] = pose_to_vectors(r_wb, t_wb)
        placed[view] = True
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
        fixed_views=~placed,
    )
    return fitted.view_rvecs, fitted.view_tvecs, placed


@dataclass(frozen=True)
class _Refit:
    views: int  # boards the other cameras could place
    rms_px: float
    move_mm: float
    turn_deg: float


def _refit_one(
    cams: list[Camera],
    board: Board,
    observations: ObservationSet,
    camera: int,
    excluded: np.ndarray,
) -> _Refit:
    """Camera ``camera`` against boards placed by every other camera not ``excluded``."""
    from inference.calibration.bundle_adjustment import (
        bundle_adjust,  # scipy: only when a check runs
    )
    flat = observations.flat(board)
    ci, vi, local, px = flat
    mine = ci == camera
    views = np.zeros(len(observations.view_names), dtype=bool)
    views[vi[mine]] = True
    use = ~excluded
    use[camera] = False
    board_r, board_t, placed = _fit_boards(cams, board, observations, use, views)
    rows = mine & placed[vi]
    n_views = int(np.unique(vi[rows]).size)
    if n_views == 0:
        return _Refit(0, float("nan"), float("nan"), float("nan"))
    world = rotate(board_r[vi[rows]], local[rows]) + board_t[vi[rows]]
    cam = cams[camera]
    n = int(rows.sum())
    before = project_rows(
        np.tile(cam.rvec, (n, 1)),
        np.tile(cam.tvec, (n, 1)),
        np.tile(pack_intrinsics(cam), (n, 1)),
        np.full(n, cam.fisheye),
        world,
    )
    rms = float(np.sqrt(np.mean(np.sum((before - px[rows]) ** 2, axis=1))))
    others = np.ones(len(cams), dtype=bool)
    others[camera] = False
    refit = bundle_adjust(
        cams,
        board_r,
        board_t,
        ci[rows],
        vi[rows],
        local[rows],
        px[rows],
        fixed_camera=None,
        fixed_cameras=others,
        fixed_views=np.ones(views.size, bool),
    ).cameras[camera]
    move = float(np.linalg.norm(refit.center - cam.center) * 1000.0)
    turn = float(rotation_angle_deg(refit.rotation @ cam.rotation.T))
    return _Refit(n_views, rms, move, turn)


def _refit_all(
    cams: list[Camera], board: Board, observations: ObservationSet, excluded: np.ndarray
) -> list[_Refit]:
    """Every camera against boards placed once by all cameras not ``excluded`` (its own
    pull on a board is 1/n of its error with n cameras a view, see LEAVE_ONE_OUT_BELOW)."""
    from inference.calibration.bundle_adjustment import (
        bundle_adjust,  # scipy: only when a check runs
    )
    ci, vi, local, px = observations.flat(board)
    board_r, board_t, placed = _fit_boards(
        cams, board, observations, ~excluded, np.ones(len(observations.view_names), bool)
    )
    rows = placed[vi]
    world = rotate(board_r[vi[rows]], local[rows]) + board_t[vi[rows]]
    c = ci[rows]
    before = project_rows(
        np.stack([k.rvec for k in cams])[c],
        np.stack([k.tvec for k in cams])[c],
        np.stack([pack_intrinsics(k) for k in cams])[c],
        np.array([k.fisheye for k in cams])[c],
        world,
    )
    sq = np.sum((before - px[rows]) ** 2, axis=1)
    n = len(cams)
    count = np.bincount(c, minlength=n)
    refit = bundle_adjust(
        cams,
        board_r,
        board_t,
        c,
        vi[rows],
        local[rows],
        px[rows],
        fixed_camera=None,
        fixed_cameras=count == 0,
        fixed_views=np.ones(placed.size, bool),
    ).cameras
    out = []
    for i in range(n):
        if count[i] == 0:
            out.append(_Refit(0, float("nan"), float("nan"), float("nan")))
            continue
        views = int(np.unique(vi[rows][c == i]).size)
        rms = float(np.sqrt(np.sum(sq[c == i]) / count[i]))
        move = float(np.linalg.norm(refit[i].center - cams[i].center) * 1000.0)
        turn = float(rotation_angle_deg(refit[i].rotation @ cams[i].rotation.T))
        out.append(_Refit(views, rms, move, turn))
    return out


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
    views = observations.views_per_camera()
    if int(np.sum(views > 0)) < 2:
        raise ValueError(
            f"the check needs board views in at least 2 cameras, got {int(np.sum(views > 0))}"
        )
    # Greedy: set aside the worst camera and look again, until no camera still counted on
    # to place the boards is out of bounds. "Worst" counts the residual too: a bumped
    # camera's own residual (against boards the others placed) stands out, while the
    # cameras it dragged only look moved.
    excluded = np.zeros(len(cams), dtype=bool)
    per_view = np.bincount(
        [o.view for o in observations.observations], minlength=len(observations.view_names)
    )
    leave_one_out = float(np.mean(per_view[per_view > 0])) < LEAVE_ONE_OUT_BELOW
    for _ in range(len(cams)):
        if leave_one_out:
            refits = [
                _refit_one(cams, board, observations, i, excluded)
                if views[i]
                else _Refit(0, np.nan, np.nan, np.nan)
                for i in range(len(cams))
            ]
        else:
            refits = _refit_all(cams, board, observations, excluded)
        score = np.array(
            [
                max(
                    r.move_mm / thresholds.max_move_mm,
                    r.turn_deg / thresholds.max_turn_deg,
                    r.rms_px / thresholds.max_rms_px,
                )
                for r in refits
            ]
        )
        suspects = np.flatnonzero((np.nan_to_num(score) > 1.0) & ~excluded)
        if suspects.size == 0 or int(np.sum(~excluded & (views > 0))) <= 2:
            break
        excluded[suspects[np.argmax(score[suspects])]] = True
    results = []
    for c, r in zip(cams, refits, strict=True):
        reasons = []
        if r.views < thresholds.min_views:
            reasons.append(
                f"{r.views} board views shared with other cameras, expected at least {thresholds.min_views}"
            )
        else:
            if r.rms_px > thresholds.max_rms_px:
                reasons.append(f"rms {r.rms_px:.2f} px > {thresholds.max_rms_px:g} px")
            if r.move_mm > thresholds.max_move_mm:
                reasons.append(f"moved {r.move_mm:.1f} mm > {thresholds.max_move_mm:g} mm")
            if r.turn_deg > thresholds.max_turn_deg:
                reasons.append(f"turned {r.turn_deg:.2f} deg > {thresholds.max_turn_deg:g} deg")
        verdict = Verdict.FAIL if reasons else Verdict.PASS
        results.append(
            CameraCheck(c.name, r.views, r.rms_px, r.move_mm, r.turn_deg, verdict, tuple(reasons))
        )
    return CheckResult(tuple(results), thresholds)
