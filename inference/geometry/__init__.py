"""Geometry: camera model, rig and calibration files, triangulation, refinement, skeletons.

Layer 1 of DESIGN.md: imports nothing else of the appliance. The refinement names load on
first use (they pull in scipy.sparse, ~0.3 s), so importing the package stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from inference.geometry.camera import Camera, matrix_to_rodrigues, rodrigues_to_matrix
from inference.geometry.rig import Rig
from inference.geometry.skeleton import (
    BODY_25B,
    COCO,
    MACAQUE,
    OPENMONKEYCHALLENGE,
    SKELETONS,
    Skeleton,
)
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import TriangulationResult, triangulate, warm_up

if TYPE_CHECKING:
    from inference.geometry.causal_refine import CausalRefiner
    from inference.geometry.refine import RefinedSequence, refine_sequence

_LAZY_EXPORTS = {
    "CausalRefiner": "inference.geometry.causal_refine",
    "RefinedSequence": "inference.geometry.refine",
    "refine_sequence": "inference.geometry.refine",
}

__all__ = [
    "BODY_25B",
    "COCO",
    "MACAQUE",
    "OPENMONKEYCHALLENGE",
    "SKELETONS",
    "Camera",
    "CausalRefiner",
    "RefinedSequence",
    "Rig",
    "Skeleton",
    "TriangulationResult",
    "matrix_to_rodrigues",
    "refine_sequence",
    "rodrigues_to_matrix",
    "studio_rig",
    "triangulate",
    "warm_up",
]


def __getattr__(name: str) -> Any:
    module = _LAZY_EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value
