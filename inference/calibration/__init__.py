"""Calibration of the rig: intrinsics, extrinsics by bundle adjustment, the studio frame, the morning check.

Layer 3 of DESIGN.md: stands on :mod:`inference.geometry` alone. Boards are named by SPEC
strings (:func:`parse_board`); board views on disk follow :mod:`inference.calibration.views`;
results are written with :mod:`inference.geometry.calibration_file`.
"""

from __future__ import annotations

from inference.calibration.board import Board, BoardKind, Detection, parse_board
from inference.calibration.camera_graph import DisconnectedCamerasError
from inference.calibration.check import CheckResult, CheckThresholds, Verdict, check_calibration
from inference.calibration.extrinsics import ExtrinsicsResult, calibrate_extrinsics
from inference.calibration.intrinsics import (
    IntrinsicsResult,
    View,
    calibrate_intrinsics,
    detect_views,
)
from inference.calibration.observations import ObservationSet
from inference.calibration.views import load_view_folder

__all__ = [
    "Board",
    "BoardKind",
    "CheckResult",
    "CheckThresholds",
    "Detection",
    "DisconnectedCamerasError",
    "ExtrinsicsResult",
    "IntrinsicsResult",
    "ObservationSet",
    "Verdict",
    "View",
    "calibrate_extrinsics",
    "calibrate_intrinsics",
    "check_calibration",
    "detect_views",
    "load_view_folder",
    "parse_board",
]
