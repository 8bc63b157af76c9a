"""Left/right swap resolution of the MACAQUE skeleton's symmetric pairs."""

from __future__ import annotations

import numpy as np
import pytest

from inference.geometry import Rig, studio_rig, triangulate
from inference.geometry.skeleton import MACAQUE
from inference.geometry.swaps import apply_swaps, swap_pairs_for
from inference.geometry.triangulation_synthetic import synthetic_detections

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
        triangulate(clean.points2d, rig8, backend=backend), clean.points3d, PAIRED
    )
    resolved = triangulate(swapped.points2d, rig8, backend=backend)
    assert _median_error_mm(resolved, swapped.points3d, PAIRED) <= 1.2 * reference
    # Off, the swapped views are merely outliers: fewer views support each limb.
    ignored = triangulate(swapped.points2d, rig8, swap_symmetric=False, backend=backend)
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
    result = triangulate(points2d, rig8, backend=backend)
    both_seen = np.isfinite(points2d[:, view, [right_hand, left_hand], 0]).all(axis=1)
    apart = (
        np.linalg.norm(
            data.clean2d[:, view, right_hand] - data.clean2d[:, view, left_hand], axis=-1
        )
        > 15
    )
    assert result.swapped[both_seen & apart, view][:, [right_hand, left_hand]].all()
    assert result.inliers[both_seen & apart, view][:, [right_hand, left_hand]].all()


def test_auto_policy_follows_the_landmark_count() -> None:
    np.testing.assert_array_equal(swap_pairs_for(13, None), np.array(MACAQUE.symmetric_pairs))
    assert swap_pairs_for(12, None).shape == (0, 2)
    assert swap_pairs_for(13, False).shape == (0, 2)
    with pytest.raises(
        ValueError, match=r"^swap_symmetric=True needs the 13 landmarks of the skeleton, got 17$"
    ):
        swap_pairs_for(17, True)


def test_twelve_landmarks_never_swap(rig8: Rig) -> None:
    data = synthetic_detections(rig8, 5, seed=22, swap_fraction=0.3)
    result = triangulate(data.points2d[:, :, :12], rig8)
    assert not result.swapped.any()


def test_apply_swaps_exchanges_partners() -> None:
    values = np.arange(2 * 3 * 13 * 2, dtype=float).reshape(2, 3, 13, 2)
    swapped = np.zeros((2, 3, 13), dtype=bool)
    swapped[1, 2, [4, 6]] = True
    out = apply_swaps(values, swapped)
    np.testing.assert_array_equal(out[1, 2, 4], values[1, 2, 6])
    np.testing.assert_array_equal(out[1, 2, 6], values[1, 2, 4])
    untouched = ~swapped
    np.testing.assert_array_equal(out[untouched], values[untouched])
    confidence = np.arange(2 * 3 * 13, dtype=float).reshape(2, 3, 13)
    assert apply_swaps(confidence, swapped)[1, 2, 4] == confidence[1, 2, 6]
    with pytest.raises(
        ValueError,
        match=r"^values of shape \(3, 13\) must start with the swap mask's shape \(2, 3, 13\)$",
    ):
        apply_swaps(np.zeros((3, 13)), swapped)
