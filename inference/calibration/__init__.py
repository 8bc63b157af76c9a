"""Calibration of the rig: intrinsics, extrinsics by bundle adjustment, the studio frame, the morning check.

Layer 3 of DESIGN.md: stands on :mod:`inference.geometry` alone. Boards are named by SPEC
strings (:func:`parse_board`); board views on disk follow :mod:`inference.calibration.views`;
results are written with :mod:`inference.geometry.calibration_file`.
"""

from __future__ import annotations

import importlib
from typing import Any

# Exports load on first use: `oms` builds every subcommand's parser at start-up, and the
# solvers pull in scipy.optimize (~0.25 s) that only `oms calibrate` needs.
_EXPORTS = {
    "Board": "board", "BoardKind": "board", "Detection": "board", "parse_board": "board",
    "DisconnectedCamerasError": "camera_graph",
    "CheckResult": "check", "CheckThresholds": "check", "Verdict": "check", "check_calibration": "check",
    "ExtrinsicsResult": "extrinsics", "calibrate_extrinsics": "extrinsics",
    "IntrinsicsResult": "intrinsics", "View": "intrinsics", "calibrate_intrinsics": "intrinsics",
    "detect_views": "intrinsics",
    "ObservationSet": "observations",
    "load_view_folder": "views",
}  # fmt: skip


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'inference.calibration' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"inference.calibration.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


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
