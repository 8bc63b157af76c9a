"""Geometry: camera model, rig and calibration files, triangulation, refinement, skeleton.

Layer 1 of DESIGN.md: imports nothing else of the appliance.
"""

from inference.geometry.camera import Camera, matrix_to_rodrigues, rodrigues_to_matrix
from inference.geometry.rig import Rig
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import TriangulationResult, triangulate

__all__ = [
    "Camera",
    "Rig",
    "TriangulationResult",
    "matrix_to_rodrigues",
    "rodrigues_to_matrix",
    "studio_rig",
    "triangulate",
]
