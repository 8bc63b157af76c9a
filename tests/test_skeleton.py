"""Skeletons: exported from inference.geometry, looked up by name, validated at definition."""

from __future__ import annotations

import pytest

from inference.geometry import BODY_25B, COCO, MACAQUE, OPENMONKEYCHALLENGE, SKELETONS, Skeleton


def test_the_named_skeletons() -> None:
    assert SKELETONS == {
        "macaque": MACAQUE,
        "openmonkeychallenge": OPENMONKEYCHALLENGE,
        "coco": COCO,
        "body_25b": BODY_25B,
    }
    assert [s.n_landmarks for s in SKELETONS.values()] == [13, 17, 17, 25]
    # Every landmark but the root has exactly one parent: a tree over all of them.
    for skeleton in SKELETONS.values():
        assert len(skeleton.edges) == skeleton.n_landmarks - 1
    # The 17-landmark set is the 13 plus both eyes and both elbows (DESIGN.md).
    extra = set(OPENMONKEYCHALLENGE.landmarks) - {
        "left_wrist",
        "right_wrist",
        "left_ankle",
        "right_ankle",
    }
    assert extra - set(MACAQUE.landmarks) == {"left_eye", "right_eye", "left_elbow", "right_elbow"}
    assert BODY_25B.landmarks[:17] == COCO.landmarks


def test_lookups_by_name() -> None:
    assert MACAQUE.index("neck") == MACAQUE.root
    assert MACAQUE.indices("neck", "hip") == (2, 7)
    assert MACAQUE.edges[MACAQUE.edge_index("hip", "tail")] == MACAQUE.indices("hip", "tail")
    with pytest.raises(KeyError, match=r"no landmark named 'elbow'; the skeleton has nose, head"):
        MACAQUE.index("elbow")
    with pytest.raises(KeyError, match=r"skeleton 'macaque' has no edge nose -> tail"):
        MACAQUE.edge_index("nose", "tail")


def test_bad_definitions_are_refused() -> None:
    with pytest.raises(ValueError, match=r"^skeleton 'x': 'c' is not one of its landmarks$"):
        Skeleton.from_names("x", ("a", "b"), (("a", "c"),), (), "a")
    with pytest.raises(ValueError, match=r"^skeleton 'x': landmark names repeat$"):
        Skeleton.from_names("x", ("a", "a"), (("a", "a"),), (), "a")
    with pytest.raises(ValueError, match=r"symmetric pairs \(\(1, 1\),\) repeat a landmark"):
        Skeleton.from_names("x", ("a", "b"), (("a", "b"),), (("b", "b"),), "a")
