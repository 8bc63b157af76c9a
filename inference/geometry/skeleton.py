"""The 13-landmark macaque skeleton of DESIGN.md: names, kinematic tree, symmetric pairs."""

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

    def __post_init__(self) -> None:
        n = len(self.landmarks)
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


MACAQUE = Skeleton(
    landmarks=(
        "nose",
        "head",
        "neck",
        "right_shoulder",
        "right_hand",
        "left_shoulder",
        "left_hand",
        "hip",
        "right_knee",
        "right_foot",
        "left_knee",
        "left_foot",
        "tail",
    ),
    edges=(
        (2, 1),  # neck -> head
        (1, 0),  # head -> nose
        (2, 3),  # neck -> right_shoulder
        (3, 4),  # right_shoulder -> right_hand
        (2, 5),  # neck -> left_shoulder
        (5, 6),  # left_shoulder -> left_hand
        (2, 7),  # neck -> hip
        (7, 8),  # hip -> right_knee
        (8, 9),  # right_knee -> right_foot
        (7, 10),  # hip -> left_knee
        (10, 11),  # left_knee -> left_foot
        (7, 12),  # hip -> tail
    ),
    symmetric_pairs=((3, 5), (4, 6), (8, 10), (9, 11)),
    root=2,
)

N_LANDMARKS = MACAQUE.n_landmarks
