"""Sequence refinement (offline and causal) on small synthetic sequences of a known skeleton.

The tests build their own rig and a plain per-frame DLT (the motion and its detections
come from ``triangulation_synthetic``), so most depend on nothing but the camera model,
the rig and the skeleton.
"""

from __future__ import annotations

import itertools
import re
from types import SimpleNamespace

import numpy as np
import pytest

from inference.geometry.camera import Camera
from inference.geometry.causal_refine import CausalRefiner
from inference.geometry.limbs import (
    RunningLimbLengths,
    limb_length_spread,
    limb_lengths_per_frame,
    median_limb_lengths,
)
from inference.geometry.packed_cameras import pack_camera_array
from inference.geometry.refine import RefinementWeights, refine_sequence
from inference.geometry.refine_problem import SequenceProblem, frame_evidence, observation_weights
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation_synthetic import MOTION_BONE_LENGTHS_M as BONE_LENGTHS
from inference.geometry.triangulation_synthetic import macaque_motion, observe_motion

SEED = 11
N_VIEWS = 6
J = MACAQUE.n_landmarks
# -- synthetic data ------------------------------------------------------------------------


def small_rig() -> Rig:
    """Six cameras on a 2.2 m ring, alternating heights, aimed at the animal's volume."""
    matrix = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 512.0], [0.0, 0.0, 1.0]])
    cameras = []
    for i in range(N_VIEWS):
        angle = 2 * np.pi * i / N_VIEWS
        position = (2.2 * np.cos(angle), 2.2 * np.sin(angle), 1.0 if i % 2 else 2.0)
        cameras.append(
            Camera.look_at(
                f"c{i}", np.array(position), np.array([0.0, 0.0, 0.7]), size=(1280, 1024),
                matrix=matrix, distortion=np.array([-0.1, 0.03, 0.0, 0.0]),
            )
        )  # fmt: skip
    return Rig(cameras)


def dlt(rig: Rig, points2d: np.ndarray, use: np.ndarray | None = None) -> np.ndarray:
    """(F, V, J, 2), (F, V, J) views to use -> (F, J, 3) linear triangulation (NaN if < 2 views)."""
    normalised = np.moveaxis(rig.undistort(np.moveaxis(points2d, 1, 0)), 0, 1)
    use = np.isfinite(normalised).all(-1) if use is None else use & np.isfinite(normalised).all(-1)
    p = rig.extrinsics  # (V, 3, 4)
    x, y = np.nan_to_num(normalised[..., 0]), np.nan_to_num(normalised[..., 1])
    rows_x = x[..., None] * p[None, :, None, 2] - p[None, :, None, 0]  # (F, V, J, 4)
    rows_y = y[..., None] * p[None, :, None, 2] - p[None, :, None, 1]
    a = np.concatenate([rows_x, rows_y], axis=1) * np.concatenate([use, use], axis=1)[..., None]
    _, _, vt = np.linalg.svd(np.moveaxis(a, 2, 1))  # (F, J, 2V, 4)
    h = vt[..., -1, :]
    out = h[..., :3] / h[..., 3:]
    out[use.sum(axis=1) < 2] = np.nan
    return out


def ransac_like(rig: Rig, points2d: np.ndarray, threshold_px: float = 12.0):
    """A stand-in for per-frame RANSAC: the view pair whose DLT has the most views within
    threshold wins, then the DLT of those inliers."""
    best = np.zeros(points2d.shape[:3], dtype=bool)
    for a, b in itertools.combinations(range(len(rig)), 2):
        pair = np.zeros(points2d.shape[:3], dtype=bool)
        pair[:, [a, b]] = True
        guess = dlt(rig, points2d, pair)
        error = np.linalg.norm(np.moveaxis(rig.project(guess), 0, 1) - points2d, axis=-1)
        inliers = error < threshold_px
        better = inliers.sum(axis=1) > best.sum(axis=1)
        best = np.where(better[:, None, :], inliers, best)
    return SimpleNamespace(points3d=dlt(rig, points2d, best), inliers=best)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(SEED)
    rig = small_rig()
    truth = macaque_motion(rng, 40)
    points2d, outliers = observe_motion(rig, truth, rng, noise_px=3.0, outlier_fraction=0.1)
    initial = ransac_like(rig, points2d)
    return SimpleNamespace(rig=rig, truth=truth, points2d=points2d, outliers=outliers, initial=initial)


def error_m(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(estimate - truth, axis=-1)


# -- limb lengths ---------------------------------------------------------------------------


def test_limb_lengths_of_the_synthetic_skeleton_are_its_bones(scene) -> None:
    lengths = limb_lengths_per_frame(scene.truth)
    assert lengths.shape == (40, len(MACAQUE.edges))
    np.testing.assert_allclose(lengths, np.broadcast_to(BONE_LENGTHS, lengths.shape), atol=1e-12)
    np.testing.assert_allclose(median_limb_lengths(scene.truth), BONE_LENGTHS, atol=1e-12)
    assert np.all(limb_length_spread(scene.truth) < 1e-12)


def test_median_limb_lengths_ignore_missing_ends_and_gross_errors(scene) -> None:
    points = scene.truth.copy()
    points[:5, 0] = np.nan  # nose missing: head->nose (edge 1) from the other 35 frames
    points[5:15, 4] += 0.5  # right hand wildly wrong in 10 of 40 frames
    points[:, 12] = np.nan  # tail never seen
    lengths = median_limb_lengths(points)
    np.testing.assert_allclose(lengths[:11], BONE_LENGTHS[:11], atol=1e-12)
    assert np.isnan(lengths[11])


def test_running_limb_lengths_keep_a_bounded_history() -> None:
    running = RunningLimbLengths(history_frames=3)
    assert np.all(np.isnan(running.lengths))
    pose = np.zeros((J, 3))
    for scale in (1.0, 2.0, 3.0, 4.0, 5.0):
        pose[:, 2] = scale * np.arange(J)  # every limb |child - parent| * scale along z
        running.update(pose)
    parents, children = np.array(MACAQUE.edges).T
    np.testing.assert_allclose(running.lengths, 4.0 * np.abs(children - parents))  # median of 3, 4, 5
    running.update(np.full((J, 3), np.nan))  # a frame with nothing whole is not history
    assert running.n_frames == 3


# -- the solver and the objective --------------------------------------------------------


def test_sequence_jacobian_matches_finite_differences(scene) -> None:
    points2d = scene.points2d[:5]
    initial = dlt(scene.rig, points2d)
    evidence = frame_evidence(pack_camera_array(scene.rig), points2d, observation_weights(points2d, None, None, 0.0))
    prefix = scene.truth[5:7] + 0.01  # any fixed frames joined to the smoothness term
    problem = SequenceProblem(
        scene.rig, evidence, MACAQUE, BONE_LENGTHS, initial, RefinementWeights(), prefix=prefix
    )
    x = (initial + 0.003).reshape(-1)
    analytic = problem.jacobian(x).toarray()
    step = 1e-7
    numeric = np.stack(
        [(problem.residuals(x + step * e) - problem.residuals(x - step * e)) / (2 * step) for e in np.eye(x.size)],
        axis=1,
    )
    np.testing.assert_allclose(analytic, numeric, atol=1e-4 * np.abs(numeric).max())


# -- offline refinement --------------------------------------------------------------------


def test_refinement_cuts_error_and_limb_length_spread(scene) -> None:
    initial = scene.initial
    refined = refine_sequence(scene.points2d, scene.rig, initial)
    before, after = error_m(initial.points3d, scene.truth), error_m(refined.points3d, scene.truth)
    assert np.median(after) < 0.8 * np.median(before)
    assert np.max(limb_length_spread(refined.points3d)) < 0.02
    assert np.max(limb_length_spread(refined.points3d)) < 0.5 * np.max(limb_length_spread(initial.points3d))
    np.testing.assert_allclose(refined.limb_lengths, BONE_LENGTHS, atol=0.006)  # ~3 sigma at 40 frames
    assert refined.points3d.shape == (40, J, 3)
    assert refined.reprojection_error.shape == (40, J)
    assert refined.limb_lengths.shape == (len(MACAQUE.edges),)


def test_limb_lengths_are_estimated_to_a_millimetre_or_two_from_clean_views(scene) -> None:
    rng = np.random.default_rng(SEED + 1)
    points2d, _ = observe_motion(scene.rig, scene.truth, rng, noise_px=1.0, outlier_fraction=0.0)
    refined = refine_sequence(points2d, scene.rig, ransac_like(scene.rig, points2d))
    np.testing.assert_allclose(refined.limb_lengths, BONE_LENGTHS, atol=0.002)


def test_solving_in_chunks_agrees_with_the_whole_sequence(scene) -> None:
    whole = refine_sequence(scene.points2d, scene.rig, scene.initial)
    chunked = refine_sequence(scene.points2d, scene.rig, scene.initial, chunk_frames=12)
    assert np.median(error_m(chunked.points3d, whole.points3d)) < 0.0005
    assert np.median(error_m(chunked.points3d, scene.truth)) < 1.05 * np.median(error_m(whole.points3d, scene.truth))


def test_reprojection_error_is_the_mean_over_used_views(scene) -> None:
    initial = scene.initial
    refined = refine_sequence(scene.points2d, scene.rig, initial)
    distance = np.linalg.norm(np.moveaxis(scene.rig.project(refined.points3d), 0, 1) - scene.points2d, axis=-1)
    expected = np.nanmean(np.where(initial.inliers, distance, np.nan), axis=1)
    np.testing.assert_allclose(refined.reprojection_error, expected, rtol=1e-9)
    np.testing.assert_array_equal(refined.n_views, initial.inliers.sum(axis=1))
    assert 1.0 < np.median(refined.reprojection_error) < 6.0  # ~ the 3 px noise


def test_robust_loss_rejects_outliers_without_an_inlier_mask(scene) -> None:
    initial = SimpleNamespace(points3d=dlt(scene.rig, scene.points2d))  # outliers and all
    refined = refine_sequence(scene.points2d, scene.rig, initial)
    clean = ransac_like(scene.rig, scene.points2d)
    assert np.median(error_m(refined.points3d, scene.truth)) < 0.8 * np.median(error_m(clean.points3d, scene.truth))


def test_zero_confidence_equals_a_missing_observation(scene) -> None:
    initial = scene.initial
    garbage = scene.points2d.copy()
    garbage[:, 2] = 17.0  # view 2 reports nonsense, with confidence 0
    confidence = np.ones(garbage.shape[:3])
    confidence[:, 2] = 0.0
    missing = scene.points2d.copy()
    missing[:, 2] = np.nan
    with_confidence = refine_sequence(garbage, scene.rig, initial, confidence=confidence)
    without_view = refine_sequence(missing, scene.rig, initial)
    np.testing.assert_allclose(with_confidence.points3d, without_view.points3d, atol=1e-9)


def test_a_gap_is_filled_and_what_was_never_seen_stays_nan(scene) -> None:
    points2d = scene.points2d.copy()
    initial = scene.initial
    start = initial.points3d.copy()
    hand, foot, tail = 4, 9, 12
    points2d[15:20, :, hand] = np.nan  # a 5-frame gap
    start[15:20, hand] = np.nan
    points2d[:, :, tail] = np.nan  # never seen
    start[:, tail] = np.nan
    points2d[5:, :, foot] = np.nan  # seen only in frames 0-4: not carried beyond them
    start[5:, foot] = np.nan
    points2d[10:13] = np.nan  # three whole frames lost
    start[10:13] = np.nan
    refined = refine_sequence(points2d, scene.rig, SimpleNamespace(points3d=start, inliers=initial.inliers))
    assert np.all(np.isfinite(refined.points3d[15:20, hand]))
    assert np.max(error_m(refined.points3d[15:20, hand], scene.truth[15:20, hand])) < 0.03
    seen = [j for j in range(J) if j not in (foot, tail)]
    assert np.all(np.isfinite(refined.points3d[10:13, seen]))
    assert np.max(error_m(refined.points3d[10:13, seen], scene.truth[10:13, seen])) < 0.03
    assert np.all(np.isnan(refined.points3d[:, tail]))
    assert np.all(np.isnan(refined.points3d[5:, foot])) and np.all(np.isfinite(refined.points3d[:5, foot]))
    assert np.isnan(refined.limb_lengths[11])  # hip -> tail
    assert np.all(np.isnan(refined.reprojection_error[10:13]))


def test_a_gap_longer_than_max_gap_frames_is_left_nan(scene) -> None:
    points2d = scene.points2d.copy()
    initial = scene.initial
    start = initial.points3d.copy()
    points2d[10:20, :, 0] = np.nan
    start[10:20, 0] = np.nan
    data = SimpleNamespace(points3d=start, inliers=initial.inliers)
    assert np.all(np.isnan(refine_sequence(points2d, scene.rig, data, max_gap_frames=9).points3d[10:20, 0]))
    assert np.all(np.isfinite(refine_sequence(points2d, scene.rig, data, max_gap_frames=10).points3d[10:20, 0]))


def test_nothing_triangulated_gives_nan_not_an_error(scene) -> None:
    empty = SimpleNamespace(points3d=np.full((40, J, 3), np.nan))
    refined = refine_sequence(np.full_like(scene.points2d, np.nan), scene.rig, empty)
    assert np.all(np.isnan(refined.points3d)) and np.all(np.isnan(refined.limb_lengths))


@pytest.fixture(scope="module")
def swapped_scene(scene):
    """The scene with the hands' labels exchanged in view 0 for 20 frames, triangulated
    (per-frame results too, as a live loop gets them), and a confidence per detection."""
    from inference.geometry.triangulation import triangulate

    swapped = scene.points2d.copy()
    right_hand, left_hand = 4, 6
    swapped[:20, 0, [right_hand, left_hand]] = scene.points2d[:20, 0, [left_hand, right_hand]]
    initial = triangulate(swapped, scene.rig, skeleton=MACAQUE)
    assert initial.swapped[:20, 0, right_hand].mean() > 0.5  # triangulation undid most swaps
    per_frame = [triangulate(frame, scene.rig, skeleton=MACAQUE) for frame in swapped]
    confidence = np.random.default_rng(SEED + 2).uniform(0.3, 1.0, swapped.shape[:3])
    return SimpleNamespace(points2d=swapped, initial=initial, per_frame=per_frame, confidence=confidence)


def without_swaps(result) -> SimpleNamespace:
    """A triangulation result that does not say which labels it exchanged."""
    return SimpleNamespace(points3d=result.points3d, inliers=result.inliers, camera_names=result.camera_names)


def test_refines_the_real_triangulation_from_raw_detections(scene, swapped_scene) -> None:
    from inference.geometry.triangulation import triangulate

    initial, swapped = swapped_scene.initial, swapped_scene.points2d
    refined = refine_sequence(swapped, scene.rig, initial)
    assert np.median(error_m(refined.points3d, scene.truth)) < 0.8 * np.median(error_m(initial.points3d, scene.truth))
    assert np.max(limb_length_spread(refined.points3d)) < 0.02
    # Scored against the detections as triangulation fitted them, the hands reproject well.
    assert np.median(refined.reprojection_error[:20, [4, 6]]) < 6.0
    subset = triangulate(
        swapped[:, :5], scene.rig, camera_names=["c0", "c1", "c2", "c3", "c4"], skeleton=MACAQUE
    )
    message = "initial was triangulated from cameras c0, c1, c2, c3, c4; the rig has c0, c1, c2, c3, c4, c5"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        refine_sequence(swapped, scene.rig, SimpleNamespace(points3d=subset.points3d, camera_names=subset.camera_names))


def test_raw_detections_refine_as_the_relabelled_call_did(scene, swapped_scene) -> None:
    initial, raw, confidence = swapped_scene.initial, swapped_scene.points2d, swapped_scene.confidence
    natural = refine_sequence(raw, scene.rig, initial, confidence=confidence)
    relabelled = refine_sequence(
        initial.relabel(raw), scene.rig, without_swaps(initial), confidence=initial.relabel(confidence)
    )
    for field in ("points3d", "reprojection_error", "limb_lengths", "n_views"):
        np.testing.assert_array_equal(getattr(natural, field), getattr(relabelled, field))
    # Raw detections against the relabelled inlier masks would be a different problem.
    ignored = refine_sequence(raw, scene.rig, without_swaps(initial), confidence=confidence)
    assert not np.allclose(ignored.points3d[:20, [4, 6]], natural.points3d[:20, [4, 6]], atol=1e-4)


def test_causal_refiner_relabels_raw_detections_of_a_result(scene, swapped_scene) -> None:
    raw, confidence, per_frame = swapped_scene.points2d, swapped_scene.confidence, swapped_scene.per_frame
    assert any(result.swapped.any() for result in per_frame)
    natural, relabelled = (CausalRefiner(scene.rig, lag_frames=2, window_frames=6) for _ in range(2))
    for f, result in enumerate(per_frame):
        a = natural.push(raw[f], result, confidence[f])
        b = relabelled.push(
            result.relabel(raw[f]), result.points3d, result.relabel(confidence[f]), inliers=result.inliers
        )
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(natural.flush(), relabelled.flush())
    with pytest.raises(ValueError, match=r"^inliers given twice: as an argument and in initial; pass one$"):
        natural.push(raw[0], per_frame[0], inliers=per_frame[0].inliers)


# -- causal refinement ---------------------------------------------------------------------


def run_causal(scene, refiner: CausalRefiner, initial) -> tuple[list[np.ndarray | None], np.ndarray]:
    returned = [
        refiner.push(scene.points2d[f], initial.points3d[f], inliers=initial.inliers[f])
        for f in range(len(scene.truth))
    ]
    return returned, refiner.flush()


@pytest.mark.parametrize(("lag", "window"), [(0, 6), (4, 10)])
def test_causal_refiner_returns_each_frame_lag_frames_late(scene, lag: int, window: int) -> None:
    initial = scene.initial
    returned, rest = run_causal(scene, CausalRefiner(scene.rig, lag_frames=lag, window_frames=window), initial)
    assert all(r is None for r in returned[:lag])
    assert all(r is not None and r.shape == (J, 3) for r in returned[lag:])
    assert rest.shape == (lag, J, 3)
    refined = np.concatenate([np.stack(returned[lag:]), rest])
    # Output k is frame k: nearer the truth of frame k than of any other frame.
    distance = np.linalg.norm(refined[:, None] - scene.truth[None, :], axis=-1).mean(axis=-1)
    np.testing.assert_array_equal(np.argmin(distance, axis=1), np.arange(len(scene.truth)))


def test_causal_refiner_improves_on_its_input(scene) -> None:
    initial = scene.initial
    refiner = CausalRefiner(scene.rig, lag_frames=3, window_frames=10)
    returned, rest = run_causal(scene, refiner, initial)
    refined = np.concatenate([np.stack(returned[3:]), rest])
    assert np.median(error_m(refined, scene.truth)) < 0.85 * np.median(error_m(initial.points3d, scene.truth))
    assert np.max(limb_length_spread(refined)) < 0.5 * np.max(limb_length_spread(initial.points3d))
    np.testing.assert_allclose(refiner.limb_lengths, BONE_LENGTHS, atol=0.006)


def test_causal_refiner_restarts_after_flush_and_carries_short_gaps(scene) -> None:
    initial = scene.initial
    refiner = CausalRefiner(scene.rig, lag_frames=2, window_frames=6, max_gap_frames=3)
    for f in range(8):
        refiner.push(scene.points2d[f], initial.points3d[f], inliers=initial.inliers[f])
    assert refiner.flush().shape == (2, J, 3)
    assert refiner.flush().shape == (0, J, 3)
    assert refiner.push(scene.points2d[0], initial.points3d[0]) is None  # a new sequence
    nose_gone = scene.points2d.copy()
    nose_gone[:, :, 0] = np.nan
    start = initial.points3d.copy()
    start[:, 0] = np.nan
    outputs = [refiner.push(nose_gone[f], start[f]) for f in range(1, 10)]
    # Frame k is returned by push k+2; the nose was last seen at frame 0.
    nose = np.array([o[0] for o in outputs[1:]])  # frames 0..7
    assert np.all(np.isfinite(nose[:4])) and np.all(np.isnan(nose[4:]))


# -- bad input -----------------------------------------------------------------------------


def test_refine_sequence_rejects_bad_input_with_exact_messages(scene) -> None:
    initial = scene.initial
    rig, points2d = scene.rig, scene.points2d
    cases = [
        (points2d[0], initial, "points2d must have shape (F, V, J, 2), got (6, 13, 2)"),
        (points2d[:, :4], initial, "points2d has 4 views, the rig has 6 cameras"),
        (points2d[:, :, :12], initial, "points2d has 12 landmarks, the skeleton has 13"),
        (points2d[:0], initial, "points2d has no frames"),
        (points2d[:30], initial, "initial has 40 frames, points2d has 30"),
        (points2d, SimpleNamespace(points3d=initial.points3d[..., :2]),
         "initial.points3d must have shape (F, 13, 3), got (40, 13, 2)"),
        (points2d, SimpleNamespace(points3d=initial.points3d, inliers=initial.inliers[:, :3]),
         "initial.inliers must be a bool array of shape (40, 6, 13), got bool (40, 3, 13)"),
        (points2d, SimpleNamespace(points3d=initial.points3d, swapped=np.zeros((40, 6, 13), dtype=int)),
         "initial.swapped must be a bool array of shape (40, 6, 13), got int64 (40, 6, 13)"),
    ]  # fmt: skip
    for bad_points, bad_initial, message in cases:
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            refine_sequence(bad_points, rig, bad_initial)
    with pytest.raises(TypeError, match=r"^initial must have a points3d attribute \(a TriangulationResult\), got ndarray$"):
        refine_sequence(points2d, rig, initial.points3d)
    with pytest.raises(ValueError, match=r"^confidence must have shape \(40, 6, 13\), got \(40, 6\)$"):
        refine_sequence(points2d, rig, initial, confidence=np.ones((40, 6)))
    with pytest.raises(ValueError, match=r"^confidence must be >= 0 \(NaN = missing\), got a minimum of -0\.5$"):
        refine_sequence(points2d, rig, initial, confidence=np.full((40, 6, 13), -0.5))
    with pytest.raises(ValueError, match=r"^max_gap_frames must be an integer >= 0, got -1$"):
        refine_sequence(points2d, rig, initial, max_gap_frames=-1)
    with pytest.raises(ValueError, match=r"^chunk_frames must be an integer >= 1, got 0$"):
        refine_sequence(points2d, rig, initial, chunk_frames=0)
    with pytest.raises(ValueError, match=r"^limb_sigma_m must be a finite number > 0, got 0\.0$"):
        RefinementWeights(limb_sigma_m=0.0)


def test_causal_refiner_rejects_bad_input_with_exact_messages(scene) -> None:
    with pytest.raises(ValueError, match=r"^lag_frames must be an integer >= 0, got -1$"):
        CausalRefiner(scene.rig, lag_frames=-1)
    with pytest.raises(
        ValueError, match=r"^window_frames must be an integer >= max\(3, lag_frames \+ 1\) = 6, got 5$"
    ):
        CausalRefiner(scene.rig, lag_frames=5, window_frames=5)
    refiner = CausalRefiner(scene.rig, lag_frames=1, window_frames=4)
    frame, start = scene.points2d[0], scene.truth[0]
    cases = [
        ((scene.points2d[:2], start), "points2d must have shape (V, J, 2), got (2, 6, 13, 2)"),
        ((frame[:5], start), "points2d has 5 views, the rig has 6 cameras"),
        ((frame[:, :3], start), "points2d has 3 landmarks, the skeleton has 13"),
        ((frame, start[:3]), "initial must have shape (13, 3), got (3, 3)"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            refiner.push(*args)
    with pytest.raises(ValueError, match=r"^inliers must be a bool array of shape \(6, 13\), got int64 \(6, 13\)$"):
        refiner.push(frame, start, inliers=np.ones((6, 13), dtype=np.int64))
    assert refiner.flush().shape == (0, J, 3)  # rejected frames left no trace
