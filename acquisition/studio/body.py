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
_REFERENCE_BONE_LENGTHS_M: dict[tuple[str, str], float] = {
    ("neck", "head"): 0.09,
    ("head", "nose"): 0.07,
    ("neck", "right_shoulder"): 0.07,
    ("right_shoulder", "right_hand"): 0.36,  # the arm, elbow unmodelled
    ("neck", "left_shoulder"): 0.07,
    ("left_shoulder", "left_hand"): 0.36,
    ("neck", "hip"): 0.34,  # the trunk
    ("hip", "right_knee"): 0.17,
    ("right_knee", "right_foot"): 0.20,
    ("hip", "left_knee"): 0.17,
    ("left_knee", "left_foot"): 0.20,
    ("hip", "tail"): 0.22,
}
REFERENCE_BONE_LENGTHS_M = np.array(
    [
        _REFERENCE_BONE_LENGTHS_M[(MACAQUE.landmarks[parent], MACAQUE.landmarks[child])]
        for parent, child in MACAQUE.edges
    ]
)

# The body surface: capsules between two landmarks (equal ends make a sphere), radius of
# the reference animal. Landmarks lie on the capsule axes, inside the surface.
_CAPSULES: dict[str, tuple[str, str]] = {
    "trunk": ("neck", "hip"),
    "neck": ("neck", "head"),
    "skull": ("head", "head"),
    "snout": ("head", "nose"),
    "right_girdle": ("neck", "right_shoulder"),
    "right_arm": ("right_shoulder", "right_hand"),
    "left_girdle": ("neck", "left_shoulder"),
    "left_arm": ("left_shoulder", "left_hand"),
    "right_thigh": ("hip", "right_knee"),
    "right_shin": ("right_knee", "right_foot"),
    "left_thigh": ("hip", "left_knee"),
    "left_shin": ("left_knee", "left_foot"),
    "tail": ("hip", "tail"),
}
CAPSULE_NAMES = tuple(_CAPSULES)
CAPSULE_ENDS = np.array([MACAQUE.indices(*ends) for ends in _CAPSULES.values()], dtype=np.intp)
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
