"""The synthetic rhesus macaque's body: segment lengths, capsule radii, size per animal.

Lengths follow a reference 8 kg adult rhesus; an animal of mass ``m`` (5.5-12 kg, the
range of the paper's subjects) is the reference scaled isometrically by
``(m / 8 kg)^(1/3)``, so every segment and every radius scales by the same factor.
The skeleton is :data:`inference.geometry.skeleton.MACAQUE` (13 landmarks); each bone is
one edge of its kinematic tree, and a pose is built from bone directions by forward
kinematics so that bone lengths stay exactly those of the animal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.geometry.skeleton import MACAQUE

MIN_MASS_KG = 5.5
MAX_MASS_KG = 12.0
REFERENCE_MASS_KG = 8.0

# Straight landmark-to-landmark distances of the reference animal, per MACAQUE edge.
_REFERENCE_BONE_LENGTHS_M: dict[tuple[int, int], float] = {
    (2, 1): 0.09,  # neck -> head
    (1, 0): 0.07,  # head -> nose
    (2, 3): 0.07,  # neck -> right_shoulder
    (3, 4): 0.36,  # right_shoulder -> right_hand (arm, elbow unmodelled)
    (2, 5): 0.07,  # neck -> left_shoulder
    (5, 6): 0.36,  # left_shoulder -> left_hand
    (2, 7): 0.34,  # neck -> hip (the trunk)
    (7, 8): 0.17,  # hip -> right_knee
    (8, 9): 0.20,  # right_knee -> right_foot
    (7, 10): 0.17,  # hip -> left_knee
    (10, 11): 0.20,  # left_knee -> left_foot
    (7, 12): 0.22,  # hip -> tail
}
REFERENCE_BONE_LENGTHS_M = np.array([_REFERENCE_BONE_LENGTHS_M[e] for e in MACAQUE.edges])

# The body surface: capsules between two landmarks (equal ends make a sphere), radius of
# the reference animal. Landmarks lie on the capsule axes, inside the surface.
CAPSULE_NAMES = (
    "trunk", "neck", "skull", "snout",
    "right_girdle", "right_arm", "left_girdle", "left_arm",
    "right_thigh", "right_shin", "left_thigh", "left_shin", "tail",
)  # fmt: skip
CAPSULE_ENDS = np.array(
    [
        [2, 7],
        [2, 1],
        [1, 1],
        [1, 0],
        [2, 3],
        [3, 4],
        [2, 5],
        [5, 6],
        [7, 8],
        [8, 9],
        [7, 10],
        [10, 11],
        [7, 12],
    ],
    dtype=np.intp,
)
REFERENCE_CAPSULE_RADII_M = np.array(
    [0.075, 0.040, 0.052, 0.030, 0.042, 0.025, 0.042, 0.025, 0.040, 0.026, 0.040, 0.026, 0.013]
)
N_CAPSULES = len(CAPSULE_NAMES)


@dataclass(frozen=True)
class BodySize:
    """One animal's size: its mass and the lengths and radii that follow from it."""

    mass_kg: float

    def __post_init__(self) -> None:
        if not MIN_MASS_KG <= self.mass_kg <= MAX_MASS_KG:
            raise ValueError(
                f"macaque mass must be within {MIN_MASS_KG}..{MAX_MASS_KG} kg, got {self.mass_kg!r}"
            )

    @property
    def scale(self) -> float:
        """Isometric length factor relative to the 8 kg reference animal."""
        return float((self.mass_kg / REFERENCE_MASS_KG) ** (1.0 / 3.0))

    @property
    def bone_lengths_m(self) -> np.ndarray:
        """(12,) length of each MACAQUE edge, in edge order."""
        return REFERENCE_BONE_LENGTHS_M * self.scale

    @property
    def capsule_radii_m(self) -> np.ndarray:
        """(13,) radius of each body capsule, in CAPSULE_NAMES order."""
        return REFERENCE_CAPSULE_RADII_M * self.scale

    @classmethod
    def random(cls, rng: np.random.Generator) -> BodySize:
        """A mass drawn uniformly from the 5.5-12 kg range."""
        return cls(float(rng.uniform(MIN_MASS_KG, MAX_MASS_KG)))


def forward_kinematics(root: np.ndarray, directions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Landmark positions from the root position and unit bone directions.

    ``root`` (..., 3) is the neck; ``directions`` (..., 12, 3) the direction of each
    MACAQUE edge from parent to child (normalised here); ``lengths`` (12,) metres.
    Returns (..., 13, 3). Bone lengths of the result equal ``lengths`` exactly (to
    rounding), whatever the directions.
    """
    directions = np.asarray(directions, dtype=np.float64)
    norms = np.linalg.norm(directions, axis=-1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ValueError("bone directions must be non-zero vectors")
    bones = directions / norms * np.asarray(lengths)[:, None]
    points = np.empty((*directions.shape[:-2], MACAQUE.n_landmarks, 3))
    points[..., MACAQUE.root, :] = root
    for e, (parent, child) in enumerate(MACAQUE.edges):
        points[..., child, :] = points[..., parent, :] + bones[..., e, :]
    return points


def bone_vectors(points: np.ndarray) -> np.ndarray:
    """(..., 13, 3) landmarks -> (..., 12, 3) child minus parent per MACAQUE edge."""
    edges = np.array(MACAQUE.edges)
    return points[..., edges[:, 1], :] - points[..., edges[:, 0], :]
