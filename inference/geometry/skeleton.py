"""Skeletons: landmark names, kinematic tree, symmetric (left/right) pairs.

The only place in the appliance that knows landmark indices: everything else asks a
skeleton by name (``MACAQUE.index("neck")``, ``MACAQUE.edge_index("neck", "hip")``).
Defined here: ``MACAQUE`` (the 13 landmarks of the OpenMonkeyStudio release, DESIGN.md),
``OPENMONKEYCHALLENGE`` (its 17-landmark set: the 13 plus eyes and elbows, in the
challenge's order), ``COCO`` (the 17 COCO person keypoints) and ``BODY_25B`` (OpenPose's
experimental 25-keypoint body model). ``SKELETONS`` maps their names to them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """Landmark names in index order, and the kinematic tree as (parent, child) edges.

    ``edges`` are ordered root-first (a parent's edge comes before its children's), so
    walking them in order visits the tree from the root outwards.
    """

    landmarks: tuple[str, ...]
    edges: tuple[tuple[int, int], ...]
    symmetric_pairs: tuple[tuple[int, int], ...]  # (right, left) landmarks swapped by a mirror
    root: int
    name: str = "custom"

    def __post_init__(self) -> None:
        n = len(self.landmarks)
        if len(set(self.landmarks)) != n:
            raise ValueError(f"skeleton {self.name!r}: landmark names repeat")
        paired = [j for pair in self.symmetric_pairs for j in pair]
        if len(set(paired)) != len(paired) or not all(0 <= j < n for j in paired):
            raise ValueError(
                f"skeleton {self.name!r}: symmetric pairs {self.symmetric_pairs} repeat a landmark or leave 0..{n - 1}"
            )
        seen = {self.root}
        for parent, child in self.edges:
            if parent not in seen:
                raise ValueError(f"skeleton edge ({parent}, {child}): parent not yet reached from the root")
            if child in seen or not 0 <= child < n:
                raise ValueError(f"skeleton edge ({parent}, {child}): child repeated or out of range")
            seen.add(child)
        if len(seen) != n:
            raise ValueError(f"skeleton tree reaches {len(seen)} of {n} landmarks")

    @property
    def n_landmarks(self) -> int:
        return len(self.landmarks)

    def index(self, name: str) -> int:
        try:
            return self.landmarks.index(name)
        except ValueError:
            raise KeyError(f"no landmark named {name!r}; the skeleton has {', '.join(self.landmarks)}") from None

    def indices(self, *names: str) -> tuple[int, ...]:
        """The indices of several landmarks, in the order given."""
        return tuple(self.index(n) for n in names)

    def edge_index(self, parent: str, child: str) -> int:
        """Position in ``edges`` of the bone from ``parent`` to ``child``."""
        edge = (self.index(parent), self.index(child))
        try:
            return self.edges.index(edge)
        except ValueError:
            raise KeyError(f"skeleton {self.name!r} has no edge {parent} -> {child}") from None

    @classmethod
    def from_names(
        cls,
        name: str,
        landmarks: tuple[str, ...],
        edges: tuple[tuple[str, str], ...],
        symmetric_pairs: tuple[tuple[str, str], ...],
        root: str,
    ) -> Skeleton:
        """A skeleton whose edges, (right, left) pairs and root are given by landmark name."""

        def at(landmark: str) -> int:
            if landmark not in landmarks:
                raise ValueError(f"skeleton {name!r}: {landmark!r} is not one of its landmarks")
            return landmarks.index(landmark)

        return cls(
            landmarks=landmarks,
            edges=tuple((at(a), at(b)) for a, b in edges),
            symmetric_pairs=tuple((at(r), at(left)) for r, left in symmetric_pairs),
            root=at(root),
            name=name,
        )

    @property
    def parents(self) -> np.ndarray:
        """(J,) parent index of each landmark, -1 for the root."""
        parents = np.full(self.n_landmarks, -1, dtype=np.intp)
        for parent, child in self.edges:
            parents[child] = parent
        return parents

    @property
    def swap_permutation(self) -> np.ndarray:
        """(J,) landmark order with every symmetric pair exchanged (left <-> right)."""
        perm = np.arange(self.n_landmarks)
        for right, left in self.symmetric_pairs:
            perm[right], perm[left] = left, right
        return perm


MACAQUE = Skeleton.from_names(
    "macaque",
    landmarks=(
        "nose", "head", "neck",
        "right_shoulder", "right_hand", "left_shoulder", "left_hand",
        "hip", "right_knee", "right_foot", "left_knee", "left_foot", "tail",
    ),
    edges=(
        ("neck", "head"), ("head", "nose"),
        ("neck", "right_shoulder"), ("right_shoulder", "right_hand"),
        ("neck", "left_shoulder"), ("left_shoulder", "left_hand"),
        ("neck", "hip"),
        ("hip", "right_knee"), ("right_knee", "right_foot"),
        ("hip", "left_knee"), ("left_knee", "left_foot"),
        ("hip", "tail"),
    ),
    symmetric_pairs=(
        ("right_shoulder", "left_shoulder"), ("right_hand", "left_hand"),
        ("right_knee", "left_knee"), ("right_foot", "left_foot"),
    ),
    root="neck",
)  # fmt: skip

# The OpenMonkeyChallenge order (nose, eyes, head, neck, left arm, right arm, hip, left
# leg, right leg, tail); wrists and ankles are the 13-landmark set's hands and feet.
OPENMONKEYCHALLENGE = Skeleton.from_names(
    "openmonkeychallenge",
    landmarks=(
        "nose", "left_eye", "right_eye", "head", "neck",
        "left_shoulder", "left_elbow", "left_wrist",
        "right_shoulder", "right_elbow", "right_wrist",
        "hip", "left_knee", "left_ankle", "right_knee", "right_ankle", "tail",
    ),
    edges=(
        ("neck", "head"), ("head", "nose"), ("nose", "left_eye"), ("nose", "right_eye"),
        ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
        ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("neck", "hip"),
        ("hip", "right_knee"), ("right_knee", "right_ankle"),
        ("hip", "left_knee"), ("left_knee", "left_ankle"),
        ("hip", "tail"),
    ),
    symmetric_pairs=(
        ("right_eye", "left_eye"), ("right_shoulder", "left_shoulder"),
        ("right_elbow", "left_elbow"), ("right_wrist", "left_wrist"),
        ("right_knee", "left_knee"), ("right_ankle", "left_ankle"),
    ),
    root="neck",
)  # fmt: skip

COCO = Skeleton.from_names(
    "coco",
    landmarks=(
        "nose", "left_eye", "right_eye", "left_ear", "right_ear",
        "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist", "left_hip", "right_hip",
        "left_knee", "right_knee", "left_ankle", "right_ankle",
    ),
    # COCO has no neck or pelvis: the tree hangs from the nose through the shoulders.
    edges=(
        ("nose", "left_eye"), ("nose", "right_eye"),
        ("left_eye", "left_ear"), ("right_eye", "right_ear"),
        ("nose", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
        ("nose", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("right_shoulder", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
        ("left_shoulder", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ),
    symmetric_pairs=(
        ("right_eye", "left_eye"), ("right_ear", "left_ear"),
        ("right_shoulder", "left_shoulder"), ("right_elbow", "left_elbow"),
        ("right_wrist", "left_wrist"), ("right_hip", "left_hip"),
        ("right_knee", "left_knee"), ("right_ankle", "left_ankle"),
    ),
    root="nose",
)  # fmt: skip

# OpenPose BODY_25B: COCO's 17, then upper neck, head top and six foot keypoints.
BODY_25B = Skeleton.from_names(
    "body_25b",
    landmarks=(
        "nose", "left_eye", "right_eye", "left_ear", "right_ear",
        "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist", "left_hip", "right_hip",
        "left_knee", "right_knee", "left_ankle", "right_ankle",
        "upper_neck", "head_top",
        "left_big_toe", "left_small_toe", "left_heel",
        "right_big_toe", "right_small_toe", "right_heel",
    ),
    edges=(
        ("upper_neck", "head_top"), ("head_top", "nose"),
        ("nose", "left_eye"), ("nose", "right_eye"),
        ("left_eye", "left_ear"), ("right_eye", "right_ear"),
        ("upper_neck", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
        ("upper_neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("upper_neck", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
        ("right_ankle", "right_big_toe"), ("right_big_toe", "right_small_toe"), ("right_ankle", "right_heel"),
        ("upper_neck", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
        ("left_ankle", "left_big_toe"), ("left_big_toe", "left_small_toe"), ("left_ankle", "left_heel"),
    ),
    symmetric_pairs=(
        ("right_eye", "left_eye"), ("right_ear", "left_ear"),
        ("right_shoulder", "left_shoulder"), ("right_elbow", "left_elbow"),
        ("right_wrist", "left_wrist"), ("right_hip", "left_hip"),
        ("right_knee", "left_knee"), ("right_ankle", "left_ankle"),
        ("right_big_toe", "left_big_toe"), ("right_small_toe", "left_small_toe"),
        ("right_heel", "left_heel"),
    ),
    root="upper_neck",
)  # fmt: skip

SKELETONS: dict[str, Skeleton] = {
    s.name: s for s in (MACAQUE, OPENMONKEYCHALLENGE, COCO, BODY_25B)
}

N_LANDMARKS = MACAQUE.n_landmarks
