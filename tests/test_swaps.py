"""Left/right swap resolution of a skeleton's symmetric pairs (MACAQUE, OpenMonkeyChallenge, ...)."""

from __future__ import annotations

import numpy as np
import pytest

from inference.geometry import SKELETONS, Rig, studio_rig, triangulate
from inference.geometry.skeleton import MACAQUE, OPENMONKEYCHALLENGE
from inference.geometry.swaps import apply_swaps, swap_pairs_for
from inference.geometry.triangulation_synthetic import project_detections, synthetic_detections

BACKENDS = ("numba", "numpy")
PAIRED = np.array(sorted({j for pair in MACAQUE.symmetric_pairs for j in pair}))


@pytest.fixture(scope="module")
def rig8() -> Rig:
    return studio_rig(8)


def _median_error_mm(result, truth: np.ndarray, landmarks: np.ndarray) -> float:
    errors = np.linalg.norm(result.points3d - truth, axis=-1)[:, landmarks]
    return float(np.nanmedian(errors) * 1000.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_swapped_views_cost_at_most_twenty_percent(rig8: Rig, backend: str) -> None:
    # 8 views, 2 px noise; in 30 % of the views (3 of 8) left and right are exchanged.
    clean = synthetic_detections(rig8, 150, seed=20, noise_px=2.0)
    swapped = synthetic_detections(rig8, 150, seed=20, noise_px=2.0, swap_fraction=0.3)
    assert swapped.swapped_views.sum(axis=1).min() == 3
    reference = _median_error_mm(
        triangulate(clean.points2d, rig8, skeleton=MACAQUE, backend=backend), clean.points3d, PAIRED
    )
    resolved = triangulate(swapped.points2d, rig8, skeleton=MACAQUE, backend=backend)
    assert _median_error_mm(resolved, swapped.points3d, PAIRED) <= 1.2 * reference
    # Off, the swapped views are merely outliers: fewer views support each limb.
    ignored = triangulate(swapped.points2d, rig8, skeleton=None, backend=backend)
    assert not ignored.swapped.any()
    paired_inliers_on = resolved.n_inliers[:, PAIRED].mean()
    paired_inliers_off = ignored.n_inliers[:, PAIRED].mean()
    assert paired_inliers_on > paired_inliers_off + 2.0
    # Landmarks without a partner are never relabelled.
    unpaired = np.setdiff1d(np.arange(13), PAIRED)
    assert not resolved.swapped[..., unpaired].any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_single_swapped_limb_in_one_view_is_found(rig8: Rig, backend: str) -> None:
    data = synthetic_detections(rig8, 30, seed=21, noise_px=1.0)
    points2d = data.points2d.copy()
    view = 2
    right_hand, left_hand = 4, 6
    points2d[:, view, [right_hand, left_hand]] = points2d[:, view, [left_hand, right_hand]]
    result = triangulate(points2d, rig8, skeleton=MACAQUE, backend=backend)
    both_seen = np.isfinite(points2d[:, view, [right_hand, left_hand], 0]).all(axis=1)
    apart = (
        np.linalg.norm(
            data.clean2d[:, view, right_hand] - data.clean2d[:, view, left_hand], axis=-1
        )
        > 15
    )
    assert result.swapped[both_seen & apart, view][:, [right_hand, left_hand]].all()
    assert result.inliers[both_seen & apart, view][:, [right_hand, left_hand]].all()


def test_pairs_come_from_the_skeleton_given() -> None:
    np.testing.assert_array_equal(swap_pairs_for(MACAQUE, 13), np.array(MACAQUE.symmetric_pairs))
    assert swap_pairs_for(None, 13).shape == (0, 2)
    assert swap_pairs_for(OPENMONKEYCHALLENGE, 17).shape == (6, 2)
    with pytest.raises(
        ValueError,
        match=r"^points2d has 17 landmarks \(axis -2\), but skeleton 'macaque' has 13; pass the "
        r"detector's skeleton, or skeleton=None to leave left/right labels as detected$",
    ):
        swap_pairs_for(MACAQUE, 17)


@pytest.mark.parametrize("name", sorted(SKELETONS))
def test_every_left_right_landmark_is_paired(name: str) -> None:
    skeleton = SKELETONS[name]
    for right, left in skeleton.symmetric_pairs:
        r_name, l_name = skeleton.landmarks[right], skeleton.landmarks[left]
        assert r_name.startswith("right_") and l_name == "left_" + r_name.removeprefix("right_")
    sided = {j for j, n in enumerate(skeleton.landmarks) if n.startswith(("right_", "left_"))}
    assert sided == {j for pair in skeleton.symmetric_pairs for j in pair}


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_seventeen_landmark_skeleton_is_resolved(rig8: Rig, backend: str) -> None:
    # Before: swaps were resolved only for J == 13; any other skeleton kept its swaps.
    rng = np.random.default_rng(23)
    truth = rng.uniform((-0.5, -0.5, 0.3), (0.5, 0.5, 1.5), (10, 17, 3))
    points2d = project_detections(rig8, truth) + rng.normal(0.0, 1.0, (10, 8, 17, 2))
    pairs = np.array(OPENMONKEYCHALLENGE.symmetric_pairs)
    for view in (1, 5):  # two of eight views mirror every pair
        points2d[:, view, pairs.ravel()] = points2d[:, view, pairs[:, ::-1].ravel()]
    result = triangulate(points2d, rig8, skeleton=OPENMONKEYCHALLENGE, backend=backend)
    seen = np.isfinite(points2d[..., 0]).all(axis=-1)  # frames x views with every landmark
    assert result.swapped[:, [1, 5]][seen[:, [1, 5]]][:, pairs.ravel()].all()
    assert not result.swapped[:, [0, 2, 3, 4, 6, 7]].any()
    errors = np.linalg.norm(result.points3d - truth, axis=-1)
    assert np.nanmax(errors) < 0.01
    relabelled = result.relabel(points2d)
    np.testing.assert_array_equal(relabelled[:, 1][seen[:, 1]], points2d[:, 1, OPENMONKEYCHALLENGE.swap_permutation][seen[:, 1]])


def test_no_skeleton_never_swaps(rig8: Rig) -> None:
    data = synthetic_detections(rig8, 5, seed=22, swap_fraction=0.3)
    result = triangulate(data.points2d, rig8)
    assert not result.swapped.any()


def test_apply_swaps_exchanges_partners() -> None:
    values = np.arange(2 * 3 * 13 * 2, dtype=float).reshape(2, 3, 13, 2)
    swapped = np.zeros((2, 3, 13), dtype=bool)
    swapped[1, 2, [4, 6]] = True
    out = apply_swaps(values, swapped, MACAQUE)
    np.testing.assert_array_equal(out[1, 2, 4], values[1, 2, 6])
    np.testing.assert_array_equal(out[1, 2, 6], values[1, 2, 4])
    untouched = ~swapped
    np.testing.assert_array_equal(out[untouched], values[untouched])
    confidence = np.arange(2 * 3 * 13, dtype=float).reshape(2, 3, 13)
    assert apply_swaps(confidence, swapped, MACAQUE)[1, 2, 4] == confidence[1, 2, 6]
    with pytest.raises(
        ValueError,
        match=r"^values of shape \(3, 13\) must start with the swap mask's shape \(2, 3, 13\)$",
    ):
        apply_swaps(np.zeros((3, 13)), swapped, MACAQUE)
    with pytest.raises(ValueError, match=r"^swapped marks exchanged labels, so the skeleton whose pairs were resolved is needed$"):
        apply_swaps(values, swapped, None)
