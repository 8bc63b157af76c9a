"""Per-camera intrinsics from board views: OpenCV pinhole (k1 k2 p1 p2 [k3]) or fisheye (k1..k4).

Views whose board is not found, or whose reprojection RMS is an outlier among the
camera's views, are rejected and listed with the reason. The result reports the RMS, the
image coverage of the corners and the spread of board tilts, with warnings where either
is too poor to pin the lens down.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from inference.calibration.board import Board, Detection
from inference.calibration.views import VIDEO_SUFFIXES, video_frames
from inference.geometry import Camera

MIN_VIEWS = 3
# A view is an outlier when its RMS exceeds OUTLIER_FACTOR times the median view RMS and
# OUTLIER_FLOOR_PX (so that a set of uniformly excellent views loses none).
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 1.0
OUTLIER_ROUNDS = 3
# Coverage: the image is cut into COVERAGE_GRID cells; the share holding a corner.
COVERAGE_GRID = (8, 8)
MIN_COVERAGE = 0.5
# Without a board tilted at least this far, focal length and distance trade off.
MIN_TILT_SPREAD_DEG = 20.0
CALIBRATION_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)


@dataclass(frozen=True)
class View:
    """One image (or frame) of a board: ``name`` for reports, the detection or ``None``."""

    name: str
    detection: Detection | None


@dataclass(frozen=True)
class IntrinsicsResult:
    """Intrinsics of one camera (its pose left at the identity) and how well they fit."""

    camera: Camera
    rms_px: float
    used: tuple[str, ...]
    view_rms_px: tuple[float, ...]
    rejected: tuple[tuple[str, str], ...]  # (view name, reason)
    coverage: float
    tilt_deg: tuple[float, float, float]  # min, median, max over used views
    warnings: tuple[str, ...]
    board_poses: tuple[
        tuple[np.ndarray, np.ndarray], ...
    ]  # board-to-camera (rvec, tvec) of used views

    def summary(self) -> str:
        model = "fisheye" if self.camera.fisheye else "pinhole"
        k = self.camera.matrix
        return (
            f"{self.camera.name}: {model} fx={k[0, 0]:.2f} fy={k[1, 1]:.2f} cx={k[0, 2]:.2f} cy={k[1, 2]:.2f} "
            f"rms={self.rms_px:.3f} px, {len(self.used)} views used, {len(self.rejected)} rejected, "
            f"coverage {self.coverage:.0%}, tilt {self.tilt_deg[0]:.0f}-{self.tilt_deg[2]:.0f} deg"
        )


def read_grey(path: str | os.PathLike[str]) -> np.ndarray:
    """An image file as 8-bit grey; ``ValueError`` naming the file when it cannot be read."""
    image = cv2.imread(os.fspath(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{os.fspath(path)}: not a readable image file")
    return image


def _frames(path: str | os.PathLike[str], video_step: int) -> list[tuple[str, np.ndarray]]:
    """(name, grey image) of an image file, or of every ``video_step``-th frame of a video."""
    if os.path.splitext(os.fspath(path))[1].lower() in VIDEO_SUFFIXES:
        return video_frames(path, video_step)
    return [(os.path.basename(os.fspath(path)), read_grey(path))]


def detect_views(
    camera_name: str,
    paths: Sequence[str | os.PathLike[str]],
    board: Board,
    *,
    video_step: int = 10,
) -> tuple[tuple[int, int], list[View]]:
    """((width, height), views) of one camera's image (or video) files; all one size."""
    if not paths:
        raise ValueError(f"camera {camera_name!r}: no images given")
    size: tuple[int, int] | None = None
    first = ""
    views: list[View] = []
    for path in paths:
        for name, image in _frames(path, video_step):
            this = (image.shape[1], image.shape[0])
            if size is None:
                size, first = this, name
            elif this != size:
                raise ValueError(
                    f"{os.fspath(path)}: image is {this[0]}x{this[1]}, expected {size[0]}x{size[1]} "
                    f"like {first} (every image of camera {camera_name!r} must be one size)"
                )
            views.append(View(name, board.detect(image)))
    assert size is not None
    return size, views


def _view_arrays(board: Board, detection: Detection) -> tuple[np.ndarray, np.ndarray]:
    obj = board.object_points[detection.ids].astype(np.float64)
    return obj, detection.corners.astype(np.float64)


def _calibrate(
    board: Board, detections: Sequence[Detection], size: tuple[int, int], fisheye: bool, k3: bool
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    objs, imgs = zip(*(_view_arrays(board, d) for d in detections), strict=True)
    width, height = size
    f0 = 0.8 * max(width, height)
    guess = np.array([[f0, 0.0, (width - 1) / 2.0], [0.0, f0, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    if fisheye:
        # No intrinsic guess: OpenCV's own start (f from the image size) converges where
        # a guess with zero distortion can leave no corner undistortable.
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        _, k, d, rvecs, tvecs = cv2.fisheye.calibrate(
            [o.reshape(-1, 1, 3) for o in objs],
            [i.reshape(-1, 1, 2) for i in imgs],
            size,
            guess,
            np.zeros(4),
            flags=flags,
            criteria=CALIBRATION_CRITERIA,
        )
        return k, d.reshape(-1), list(rvecs), list(tvecs)
    flags = 0 if k3 else cv2.CALIB_FIX_K3
    objs32 = [o.astype(np.float32) for o in objs]
    imgs32 = [i.astype(np.float32) for i in imgs]
    _, k, d, rvecs, tvecs = cv2.calibrateCamera(
        objs32, imgs32, size, None, None, flags=flags, criteria=CALIBRATION_CRITERIA
    )
    d = d.reshape(-1)
    return k, d[:5] if k3 else d[:4], list(rvecs), list(tvecs)


def _view_rms(
    board: Board, camera: Camera, detection: Detection, rvec: np.ndarray, tvec: np.ndarray
) -> float:
    obj, img = _view_arrays(board, detection)
    posed = Camera(
        camera.name,
        camera.size,
        camera.matrix,
        camera.distortion,
        rvec.reshape(3),
        tvec.reshape(3),
        camera.fisheye,
    )
    residual = posed.project(obj) - img
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def _coverage(detections: Sequence[Detection], size: tuple[int, int]) -> float:
    gx, gy = COVERAGE_GRID
    cells = np.zeros((gy, gx), dtype=bool)
    for d in detections:
        cx = np.clip((d.corners[:, 0] / size[0] * gx).astype(int), 0, gx - 1)
        cy = np.clip((d.corners[:, 1] / size[1] * gy).astype(int), 0, gy - 1)
        cells[cy, cx] = True
    return float(cells.mean())


def _tilt_deg(rvec: np.ndarray) -> float:
    r, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    return float(np.degrees(np.arccos(np.clip(abs(r[2, 2]), 0.0, 1.0))))


def calibrate_intrinsics(
    name: str,
    views: Sequence[View],
    board: Board,
    size: tuple[int, int],
    *,
    fisheye: bool = False,
    k3: bool = False,
) -> IntrinsicsResult:
    """Intrinsics of camera ``name`` from its board ``views`` (images of ``size`` = (w, h)).

    Pinhole fits k1 k2 p1 p2 (and k3 when asked); fisheye k1..k4. Raises ``ValueError``
    when the board is found in fewer than ``MIN_VIEWS`` views.
    """
    rejected = [(v.name, "board not found") for v in views if v.detection is None]
    kept = [v for v in views if v.detection is not None]
    if len(kept) < MIN_VIEWS:
        raise ValueError(
            f"camera {name!r}: board {board.spec} found in {len(kept)} of {len(views)} images, "
            f"expected at least {MIN_VIEWS} (is the spec right? {board.kind.value} "
            f"{board.cols}x{board.rows} counts {'inner corners' if board.kind.value == 'checkerboard' else 'squares'})"
        )
    for _ in range(OUTLIER_ROUNDS):
        try:
            k, d, rvecs, tvecs = _calibrate(board, [v.detection for v in kept], size, fisheye, k3)
        except cv2.error as exc:
            model = "fisheye" if fisheye else "pinhole"
            reason = str(exc).strip().splitlines()[-1].strip("> ")
            raise ValueError(
                f"camera {name!r}: the {model} fit failed on {len(kept)} views ({reason}); "
                "add views that tilt the board and reach the image corners"
            ) from None
        camera = Camera(name, size, k, d, np.zeros(3), np.zeros(3), fisheye)
        rms = [
            _view_rms(board, camera, v.detection, r, t)
            for v, r, t in zip(kept, rvecs, tvecs, strict=True)
        ]
        limit = max(OUTLIER_FACTOR * float(np.median(rms)), OUTLIER_FLOOR_PX)
        outliers = [i for i, e in enumerate(rms) if e > limit]
        if not outliers or len(kept) - len(outliers) < MIN_VIEWS:
            break
        rejected += [
            (kept[i].name, f"outlier: rms {rms[i]:.2f} px > {limit:.2f} px") for i in outliers
        ]
        kept = [v for i, v in enumerate(kept) if i not in set(outliers)]
    detections = [v.detection for v in kept]
    n_points = sum(det.ids.size for det in detections)
    total_rms = float(
        np.sqrt(sum(e**2 * det.ids.size for e, det in zip(rms, detections, strict=True)) / n_points)
    )
    coverage = _coverage(detections, size)
    tilts = [_tilt_deg(r) for r in rvecs]
    warnings = []
    if coverage < MIN_COVERAGE:
        warnings.append(
            f"camera {name!r}: the board covered {coverage:.0%} of the image (want {MIN_COVERAGE:.0%}); "
            "show it near the edges and corners too"
        )
    if max(tilts) - min(tilts) < MIN_TILT_SPREAD_DEG:
        warnings.append(
            f"camera {name!r}: board tilts span {max(tilts) - min(tilts):.0f} deg (want {MIN_TILT_SPREAD_DEG:.0f}); "
            "tilt the board more, or the focal length is poorly determined"
        )
    return IntrinsicsResult(
        camera=camera,
        rms_px=total_rms,
        used=tuple(v.name for v in kept),
        view_rms_px=tuple(rms),
        rejected=tuple(rejected),
        coverage=coverage,
        tilt_deg=(min(tilts), float(np.median(tilts)), max(tilts)),
        warnings=tuple(warnings),
        board_poses=tuple(
            (np.asarray(r).reshape(3), np.asarray(t).reshape(3))
            for r, t in zip(rvecs, tvecs, strict=True)
        ),
    )
