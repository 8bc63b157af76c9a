"""The causal refiner's compiled solver agrees with the reference (sparse) solver."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from inference.geometry import causal_kernel
from inference.geometry.causal_refine import MIN_LIMB_SIGHTINGS, CausalRefiner, CausalSolver
from inference.geometry.limbs import RunningLimbLengths, limb_lengths_per_frame
from inference.geometry.packed_cameras import pack_camera_array
from inference.geometry.refine_problem import RefinementWeights, RobustLoss, frame_evidence
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import triangulate
from inference.geometry.triangulation_synthetic import macaque_motion, observe_motion
from tests.test_refine_lens import mixed_rig

SEED = 11


def observed_scene(rig, n_frames: int, rng: np.random.Generator):
    truth = macaque_motion(rng, n_frames, wander_m=(0.2, 0.2, 0.05), wander_sigma_frames=10.0)
    points2d, _ = observe_motion(
        rig, truth, rng, noise_px=2.0, outlier_fraction=0.1, outlier_offset_px=(20.0, 200.0)
    )
    points2d[4:9, :, 4] = np.nan  # the right hand unseen for 5 frames: limbs and smoothness carry it
    confidence = rng.uniform(0.3, 1.0, points2d.shape[:3])
    return truth, points2d, confidence


def run(rig, points2d, confidence, initial, solver: CausalSolver, **kwargs) -> np.ndarray:
    refiner = CausalRefiner(rig, solver=solver, **kwargs)
    out = []
    for f in range(points2d.shape[0]):
        result = SimpleNamespace(points3d=initial.points3d[f], inliers=initial.inliers[f], swapped=initial.swapped[f])
        frame = refiner.push(points2d[f], result, confidence[f])
        if frame is not None:
            out.append(frame)
    return np.concatenate([np.stack(out), refiner.flush()])


@pytest.mark.parametrize("loss", list(RobustLoss))
def test_compiled_solver_gives_the_reference_solution_on_every_lens_kind(loss: RobustLoss) -> None:
    rng = np.random.default_rng(SEED)
    rig = mixed_rig(rng)
    truth, points2d, confidence = observed_scene(rig, 24, rng)
    initial = triangulate(points2d, rig)
    weights = RefinementWeights(loss=loss)
    kwargs = {"lag_frames": 2, "window_frames": 8, "weights": weights, "max_gap_frames": 3}
    compiled = run(rig, points2d, confidence, initial, CausalSolver.COMPILED, **kwargs)
    reference = run(rig, points2d, confidence, initial, CausalSolver.SPARSE, **kwargs)
    np.testing.assert_array_equal(np.isnan(compiled), np.isnan(reference))
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-9)
    assert np.isnan(compiled[8, 4]).all()  # past max_gap_frames unseen: NaN, as the reference
    assert np.nanmedian(np.linalg.norm(compiled - truth, axis=-1)) < 0.02


def test_compiled_solver_matches_at_many_views() -> None:
    rng = np.random.default_rng(SEED + 1)
    rig = studio_rig(32)
    _, points2d, confidence = observed_scene(rig, 20, rng)
    initial = triangulate(points2d, rig)
    compiled = run(rig, points2d, confidence, initial, CausalSolver.COMPILED)
    reference = run(rig, points2d, confidence, initial, CausalSolver.SPARSE)
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-9)


def test_compiled_frame_evidence_is_frame_evidence() -> None:
    rng = np.random.default_rng(SEED)
    rig = mixed_rig(rng)
    cameras = pack_camera_array(rig)
    points2d = rng.uniform([200, 150], [1080, 870], size=(len(rig), 13, 2))
    points2d[1, 3] = np.nan
    weight = rng.uniform(0, 1, (len(rig), 13))
    weight[2, 5] = 0.0
    weight[1, 3] = 0.0  # as observation_weights gives a missing detection
    reference = frame_evidence(cameras, points2d[None], weight[None])
    target = np.full((len(rig), 13, 2), 7.0)
    metric = np.full((len(rig), 13, 2, 2), 7.0)
    observed = np.zeros((len(rig), 13), dtype=np.bool_)
    causal_kernel.frame_evidence_into(cameras, points2d, weight, target, metric, observed)
    np.testing.assert_array_equal(observed, weight > 0)
    keep = observed[..., None]
    np.testing.assert_allclose(np.where(keep, target, 0.0), np.where(keep, reference.normalised[0], 0.0), atol=1e-12)
    expected_metric = np.sqrt(weight)[..., None, None] * reference.lens[0]
    np.testing.assert_allclose(metric, expected_metric, rtol=1e-12, atol=1e-9)
    assert (target[~observed] == 0).all() and (metric[~observed] == 0).all()


def test_running_limb_median_is_running_limb_lengths() -> None:
    rng = np.random.default_rng(SEED)
    reference, compiled = RunningLimbLengths(history_frames=5), causal_kernel.RunningLimbMedian(12, 5)
    for k in range(12):
        points = rng.normal(size=(13, 3))
        if k % 3 == 0:
            points[[0, 4, 9]] = np.nan
        if k == 7:
            points[:] = np.nan  # no whole limb: not history
        reference.update(points)
        compiled.update(limb_lengths_per_frame(points))
        np.testing.assert_array_equal(compiled.lengths, reference.lengths)
        assert compiled.n_frames == reference.n_frames
    with pytest.raises(ValueError, match=r"^history_frames must be an integer >= 1, got 0$"):
        causal_kernel.RunningLimbMedian(12, 0)


def test_column_nanmedians_is_nanmedian() -> None:
    rng = np.random.default_rng(SEED)
    history = rng.normal(size=(9, 4))
    history[rng.uniform(size=history.shape) < 0.3] = np.nan
    history[:, 2] = np.nan
    got = causal_kernel.column_nanmedians(history, 7)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        expected = np.nanmedian(history[:7], axis=0)
    np.testing.assert_array_equal(got, expected)


def test_solver_must_be_a_causal_solver() -> None:
    with pytest.raises(ValueError, match=r"^solver must be a CausalSolver, got 'compiled'$"):
        CausalRefiner(studio_rig(4), solver="compiled")


def test_kernel_uses_the_reference_solvers_constants() -> None:
    from inference.geometry import gauss_newton, refine_problem

    for name in ("_INITIAL_DAMPING", "_DAMPING_DOWN", "_DAMPING_UP", "_MAX_DAMPING", "_DIAGONAL_FLOOR"):
        assert getattr(causal_kernel, name) == getattr(gauss_newton, name), name
    assert causal_kernel._MIN_DEPTH_M == refine_problem._MIN_DEPTH_M


def _live_stream_with_a_bad_start(n_frames: int = 30, n_bad: int = 2):
    """A clean 8-view stream whose first frames carry what a live detector gives while it
    finds the animal: the hip and both knees triangulated 0.4 m off from two views."""
    rng = np.random.default_rng(7)
    rig = studio_rig(8)
    truth = macaque_motion(rng, n_frames, wander_m=(0.3, 0.3, 0.05), wander_sigma_frames=20.0)
    points2d, _ = observe_motion(rig, truth, rng, noise_px=1.0, outlier_fraction=0.0, outlier_offset_px=(20.0, 300.0))
    initial = triangulate(points2d, rig)
    points3d, inliers = initial.points3d.copy(), initial.inliers.copy()
    bad = [MACAQUE.landmarks.index(n) for n in ("hip", "right_knee", "left_knee")]
    for f in range(n_bad):
        wrong = truth[f, bad] + np.array([0.4, -0.2, 0.1])
        points3d[f, bad] = wrong
        projected = rig.project(wrong)  # (V, n, 2): two views agree on the wrong point
        points2d[f][:, bad] = rng.uniform(0, 1000, size=(8, len(bad), 2))
        points2d[f][:2, bad] = projected[:2]
        inliers[f][:, bad] = False
        inliers[f][:2, bad] = True
    return rig, truth, points2d, points3d, inliers, n_bad


def test_bad_early_frames_do_not_teach_the_refiner_limb_lengths() -> None:
    # The live demo's failure (benchmarks/live_refine_diag.py): limb lengths learned from
    # the first, badly triangulated frames held the skeleton away from good evidence.
    rig, truth, points2d, points3d, inliers, n_bad = _live_stream_with_a_bad_start()
    refiner = CausalRefiner(rig, lag_frames=0, window_frames=15)
    refined = np.stack([refiner.push(points2d[f], points3d[f], inliers=inliers[f]) for f in range(len(truth))])
    after = slice(n_bad, None)
    unrefined_error = np.linalg.norm(points3d[after] - truth[after], axis=-1)
    refined_error = np.linalg.norm(refined[after] - truth[after], axis=-1)
    # every frame after the bad ones, its worst landmark: within 2 cm of the triangulation
    # (the smoothness term still remembers the bad frames for a frame or two); before the
    # fix the refiner was 16-32 cm off for two frames
    excess = refined_error.max(axis=1) - unrefined_error.max(axis=1)
    assert excess.max() <= 0.02, excess
    assert np.median(refined_error) <= np.median(unrefined_error) + 0.002
    # learned from the good frames only, the lengths are the truth's
    truth_lengths = limb_lengths_per_frame(truth[0], MACAQUE)
    assert np.allclose(refiner.limb_lengths, truth_lengths, atol=0.01)


def test_a_limb_is_no_prior_until_seen_in_enough_frames() -> None:
    rig, _, points2d, points3d, inliers, _ = _live_stream_with_a_bad_start(n_frames=8, n_bad=0)
    refiner = CausalRefiner(rig, lag_frames=0)
    for f in range(MIN_LIMB_SIGHTINGS - 1):
        refiner.push(points2d[f], points3d[f], inliers=inliers[f])
        assert np.isnan(refiner._limb_prior()).all()
    refiner.push(points2d[MIN_LIMB_SIGHTINGS - 1], points3d[MIN_LIMB_SIGHTINGS - 1], inliers=inliers[MIN_LIMB_SIGHTINGS - 1])
    assert np.isfinite(refiner._limb_prior()).all()


_WARM_UP_SCRIPT = """
from types import SimpleNamespace
import numba
import numpy as np
from inference.geometry import causal_kernel
from inference.geometry.causal_refine import CausalRefiner, warm_up_refiner
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import triangulate
from inference.geometry.triangulation_synthetic import macaque_motion, observe_motion

def signatures():
    return {
        name: tuple(value.signatures)
        for name, value in vars(causal_kernel).items()
        if isinstance(value, numba.core.registry.CPUDispatcher)
    }

before = signatures()
assert before and not any(before.values()), before  # a fresh interpreter: nothing compiled or loaded yet
seconds = warm_up_refiner()
assert seconds > 0
warmed = signatures()
assert warmed["solve_window"] and warmed["frame_evidence_into"], warmed
# a live stream as the pose server refines it: another rig, its own lag, a bridged gap
rng = np.random.default_rng(3)
rig = studio_rig(8)
truth = macaque_motion(rng, 20, wander_m=(0.2, 0.2, 0.05), wander_sigma_frames=10.0)
points2d, _ = observe_motion(rig, truth, rng, noise_px=1.0, outlier_fraction=0.0, outlier_offset_px=(20.0, 200.0))
confidence = rng.uniform(0.3, 1.0, points2d.shape[:3])
initial = triangulate(points2d, rig)
refiner = CausalRefiner(rig, lag_frames=2, window_frames=15, skeleton=MACAQUE)
for f in range(len(truth)):
    if f == 12:
        refiner.push(np.full(points2d[f].shape, np.nan), np.full((MACAQUE.n_landmarks, 3), np.nan))
    else:
        frame = SimpleNamespace(points3d=initial.points3d[f], inliers=initial.inliers[f], swapped=initial.swapped[f])
        refiner.push(points2d[f], frame, confidence[f])
live = signatures()
assert live == warmed, {k: (warmed[k], live[k]) for k in live if live[k] != warmed[k]}
print("ok")
"""


def test_warming_up_the_refiner_compiles_the_kernels_a_live_frame_runs() -> None:
    # the pose server warms up before its first frame (a fresh install compiled for seconds
    # mid-stream). In a fresh interpreter no kernel has a signature until warm-up compiles it
    # (or loads it from numba's cache); after warm-up a live stream adds none.
    import os
    import pathlib
    import subprocess
    import sys

    repo = pathlib.Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", _WARM_UP_SCRIPT],
        env={**os.environ, "PYTHONPATH": str(repo)},
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok"], done.stdout
