"""Board observations of a rig: which camera saw which board view, with what corners.

A *view* is one instant of the board (one synchronised trigger index, one file stem in
every camera's folder); an *observation* is one camera's detection of it. Board-to-camera
poses come from planar PnP on undistorted corners, so pinhole and fisheye lenses are
handled alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from inference.calibration.board import Board, Detection
from inference.geometry import Camera, rodrigues_to_matrix

# An observation whose own PnP fit leaves more than this RMS (px) is not a board (a
# mis-detection, a flipped marker set) and is dropped before the graph is built.
MAX_PNP_RMS_PX = 5.0


@dataclass(frozen=True)
class Observation:
    """Camera ``camera`` (rig index) saw board view ``view`` (index) at these corners."""

    camera: int
    view: int
    detection: Detection


@dataclass(frozen=True)
class ObservationSet:
    """Every observation, with the names of cameras and views they index."""

    camera_names: tuple[str, ...]
    view_names: tuple[str, ...]
    observations: tuple[Observation, ...]

    @classmethod
    def from_mapping(
        cls, camera_names: Sequence[str], detections: Mapping[str, Mapping[str, Detection | None]]
    ) -> ObservationSet:
        """From ``{camera name: {view name: detection or None}}``; views ordered by name."""
        unknown = sorted(set(detections) - set(camera_names))
        if unknown:
            raise ValueError(
                f"detections for unknown camera(s) {', '.join(map(repr, unknown))}; expected {', '.join(map(repr, camera_names))}"
            )
        view_names = sorted({v for per in detections.values() for v in per})
        view_index = {v: i for i, v in enumerate(view_names)}
        obs = []
        for c, name in enumerate(camera_names):
            for view, det in detections.get(name, {}).items():
                if det is not None:
                    obs.append(Observation(c, view_index[view], det))
        return cls(tuple(camera_names), tuple(view_names), tuple(obs))

    def flat(self, board: Board) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(camera (P,), view (P,), board points (P, 3), pixels (P, 2)) over every corner."""
        if not self.observations:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 2))
        cams = np.concatenate([np.full(o.detection.ids.size, o.camera) for o in self.observations])
        views = np.concatenate([np.full(o.detection.ids.size, o.view) for o in self.observations])
        points = np.concatenate([board.object_points[o.detection.ids] for o in self.observations])
        pixels = np.concatenate([o.detection.corners for o in self.observations])
        return cams.astype(np.intp), views.astype(np.intp), points, pixels

    def views_per_camera(self) -> np.ndarray:
        counts = np.zeros(len(self.camera_names), dtype=np.int64)
        for o in self.observations:
            counts[o.camera] += 1
        return counts

    def shared_views(self) -> np.ndarray:
        """(C, C) number of board views each camera pair saw together (diagonal: each camera's own)."""
        c = len(self.camera_names)
        seen = np.zeros((c, len(self.view_names)), dtype=np.int64)
        for o in self.observations:
            seen[o.camera, o.view] = 1
        return seen @ seen.T


def camera_at_origin(camera: Camera) -> Camera:
    """``camera``'s lens at the origin of its own frame (no rotation, no translation): it
    projects points given in camera coordinates."""
    return Camera(
        camera.name,
        camera.size,
        camera.matrix,
        camera.distortion,
        np.zeros(3),
        np.zeros(3),
        camera.fisheye,
    )


def board_pose(
    camera: Camera, board: Board, detection: Detection
) -> tuple[np.ndarray, np.ndarray, float]:
    """(R (3, 3), t (3,), rms px) of the board in ``camera``'s frame by planar PnP."""
    obj = board.object_points[detection.ids].astype(np.float64)
    normalised = camera.undistort(detection.corners)
    ok, rvec, tvec = cv2.solvePnP(
        obj, normalised.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE
    )
    if not ok:
        return np.eye(3), np.zeros(3), np.inf
    rvec, tvec = cv2.solvePnPRefineLM(
        obj, normalised.reshape(-1, 1, 2), np.eye(3), None, rvec, tvec
    )
    r = rodrigues_to_matrix(rvec.reshape(3))
    t = tvec.reshape(3)
    free = camera_at_origin(camera)
    residual = free.project(obj @ r.T + t) - detection.corners
    if not np.all(np.isfinite(residual)):
        return r, t, np.inf
    return r, t, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
