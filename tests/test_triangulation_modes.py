"""Triangulation settings of issue 9: the angular threshold, consensus ranking, min_inliers,
the plain DLT mode, the two reprojection errors and warm_up()."""

from __future__ import annotations

import numpy as np
import pytest

from inference.geometry import Camera, Rig, studio_rig, triangulate

BACKENDS = ("numba", "numpy")
X = np.array([0.1, -0.2, 1.0])


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


def _pixels(rig: Rig, point: np.ndarray) -> np.ndarray:
    return rig.project(point[None])[:, 0]  # (V, 2)


@pytest.mark.parametrize("seed", range(6))
def test_a_consensus_of_four_beats_a_pair_that_fits_itself(seed: int, backend: str) -> None:
    # The case: four views agree with ~9 px residuals (f = 787), two views fit
    # another point exactly. At the old defaults (10 px, cost-first) seed 3 kept the pair.
    rig = studio_rig(6)
    rng = np.random.default_rng(seed)
    points2d = _pixels(rig, X)
    angle = rng.uniform(0, 2 * np.pi, 4)
    points2d[:4] += 9.0 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    points2d[4:] = _pixels(rig, X + np.array([0.0, 0.0, 0.25]))[4:]
    result = triangulate(points2d[:, None], rig, backend=backend)
    np.testing.assert_array_equal(result.inliers[:, 0], [True] * 4 + [False] * 2)
    assert np.linalg.norm(result.points3d[0] - X) < 0.02
    assert result.n_present[0] == 6
    # Over the inliers the error is the noise; over every present view it counts the pair.
    assert result.reprojection_error_inliers[0] < 12.0 < result.reprojection_error_present[0]


def _scaled(rig: Rig, factor: float) -> Rig:
    cameras = []
    for cam in rig:
        matrix = cam.matrix.copy()
        matrix[:2] *= factor
        size = (round(cam.size[0] * factor), round(cam.size[1] * factor))
        cameras.append(
            Camera(cam.name, size, matrix, cam.distortion, cam.rvec, cam.tvec, cam.fisheye)
        )
    return Rig(cameras)


def test_the_threshold_is_an_angle(backend: str) -> None:
    # The same rig at twice the resolution, with detector error twice as many pixels:
    # the same views are inliers (a threshold in pixels would reject more of them).
    rig = studio_rig(8)
    rng = np.random.default_rng(3)
    truth = rng.uniform((-0.5, -0.5, 0.3), (0.5, 0.5, 1.5), (30, 3))
    error = rng.normal(0.0, 6.0, (8, 30, 2))
    results = []
    for factor in (1.0, 2.0):
        scaled = _scaled(rig, factor)
        points2d = scaled.project(truth[None])[:, 0] + factor * error  # (V, J, 2)
        results.append(triangulate(points2d, scaled, backend=backend))
    np.testing.assert_array_equal(results[0].inliers, results[1].inliers)
    assert (~results[0].inliers).sum() > 0  # some 6 px-noise tails are rejected at all


def test_min_inliers_refuses_two_view_fits_where_three_are_present(backend: str) -> None:
    rig = studio_rig(3)
    points2d = _pixels(rig, X)
    points2d[2] += 200.0  # one of three views far off
    two = triangulate(points2d[:, None], rig, backend=backend)
    assert two.valid[0] and two.n_inliers[0] == 2
    three = triangulate(points2d[:, None], rig, min_inliers=3, backend=backend)
    assert not three.valid[0] and np.isnan(three.points3d[0]).all()
    # Where only two views are present, two suffice whatever min_inliers says.
    points2d[2] = np.nan
    assert triangulate(points2d[:, None], rig, min_inliers=3, backend=backend).valid[0]


def test_dlt_mode_uses_every_present_view(backend: str) -> None:
    rig = studio_rig(6)
    points2d = _pixels(rig, X)
    points2d[5] += 150.0
    points2d[4] = np.nan
    robust = triangulate(points2d[:, None], rig, backend=backend)
    plain = triangulate(points2d[:, None], rig, mode="dlt", backend=backend)
    np.testing.assert_array_equal(plain.inliers[:, 0], [True, True, True, True, False, True])
    assert plain.n_inliers[0] == plain.n_present[0] == 5
    np.testing.assert_allclose(
        plain.reprojection_error_inliers, plain.reprojection_error_present, rtol=1e-12
    )
    assert np.linalg.norm(robust.points3d[0] - X) < 1e-6 < np.linalg.norm(plain.points3d[0] - X)
    # Noise-free and outlier-free, the plain fit is exact.
    clean = triangulate(_pixels(rig, X)[:, None], rig, mode="dlt", backend=backend)
    assert np.linalg.norm(clean.points3d[0] - X) < 1e-9


_WARM_UP_SCRIPT = """
import sys
import numba
import numpy as np
from inference.geometry import studio_rig, triangulate, warm_up
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation_synthetic import synthetic_detections

def signatures():
    return {
        (module, name): tuple(value.signatures)
        for module in list(sys.modules)
        if module.startswith("inference.")
        for name, value in vars(sys.modules[module]).items()
        if isinstance(value, numba.core.registry.CPUDispatcher)
    }

before = signatures()
assert not any(before.values()), before  # a fresh interpreter: nothing compiled or loaded yet
assert warm_up() > 0
warmed = signatures()
assert any(warmed.values()), warmed
rig = studio_rig(4)
point = np.array([0.1, -0.2, 1.0])
assert triangulate(rig.project(point[None])[:, 0][:, None], rig).valid.all()
data = synthetic_detections(studio_rig(8), 5, seed=2, noise_px=1.0)
confidence = np.random.default_rng(2).uniform(0.3, 1.0, data.points2d.shape[:-1])
triangulate(data.points2d, studio_rig(8), confidence, skeleton=MACAQUE)
triangulate(data.points2d, studio_rig(8), confidence, mode="dlt")
used = signatures()
assert used == warmed, {k: (warmed.get(k), v) for k, v in used.items() if warmed.get(k) != v}
print("ok")
"""


def test_warm_up_compiles_what_triangulate_uses() -> None:
    # in a fresh interpreter no kernel has a signature before warm_up (compiled or loaded
    # from numba's cache); after it, triangulating other rigs, frames and modes adds none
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


def _ambiguous_frame(rig: Rig, glitching: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame, 4 views x (glitching + 1) landmarks. Landmark 0 is seen by views 0-2;
    view 0's detection of it lies on the epipolar line of view 1, so the pairs (0, 1) and
    (1, 2) each fit only themselves, (0, 1) at the wrong depth. View 0's detections of
    landmarks 1..glitching are 100 px off (a detector glitch in that view)."""
    truth = X + np.array(
        [[0.0, 0.0, 0.0]] + [[0.08 * k, -0.05 * k, 0.1] for k in range(1, glitching + 1)]
    )
    points2d = rig.project(truth)  # (V, J, 2)
    ray = truth[0] - rig[1].center
    wrong = truth[0] + 0.3 * ray / np.linalg.norm(ray)  # same pixel in view 1
    points2d[0, 0] = _pixels(rig, wrong)[0]
    points2d[3, 0] = np.nan
    points2d[0, 1:] += 100.0
    confidence = np.ones(points2d.shape[:-1])
    confidence[0, 0], confidence[2, 0] = 0.9, 0.8  # plain MSAC would leave out view 2
    return points2d, confidence, wrong


def test_the_frames_evidence_about_a_view_settles_an_ambiguous_pair(backend: str) -> None:
    rig = studio_rig(4)
    points2d, confidence, wrong = _ambiguous_frame(rig, glitching=4)
    # The wrong point is far from view 2's detection: neither pair takes in the third view.
    assert np.linalg.norm(_pixels(rig, wrong)[2] - points2d[2, 0]) > 100.0
    result = triangulate(points2d, rig, confidence, backend=backend)
    np.testing.assert_array_equal(result.inliers[:, 0], [False, True, True, False])
    assert np.linalg.norm(result.points3d[0] - X) < 1e-6
    # View 0 was caught erring in the four other landmarks (seen by all four views).
    np.testing.assert_array_equal(result.inliers[0, 1:], False)
    assert (result.n_inliers[1:] == 3).all()


def test_without_evidence_against_a_view_the_pair_is_ranked_as_before(backend: str) -> None:
    # Two glitching landmarks are too few to make view 0 suspect (3 are needed): the pairs
    # are ranked by plain MSAC, which leaves out the view of lower confidence.
    rig = studio_rig(4)
    points2d, confidence, wrong = _ambiguous_frame(rig, glitching=2)
    result = triangulate(points2d, rig, confidence, backend=backend)
    np.testing.assert_array_equal(result.inliers[:, 0], [True, True, False, False])
    assert np.linalg.norm(result.points3d[0] - wrong) < 1e-6
