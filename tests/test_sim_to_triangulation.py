"""The simulated studio's output feeds the triangulator as it is: render -> triangulate."""

from __future__ import annotations

import pathlib

import numpy as np

from global_server import cli


def test_rendered_ground_truth_triangulates_back_to_the_3d_pose(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "render"
    args = ["sim", "render", "--cameras", "8", "--frames", "3", "--downscale", "8", "--seed", "11"]
    assert cli.main([*args, "--out", str(out)]) == 0
    result = tmp_path / "points3d.npz"
    status = cli.main(
        [
            "triangulate",
            str(out / "calibration.toml"),
            str(out / "ground_truth.npz"),
            "-o",
            str(result),
        ]
    )
    assert status == 0
    with np.load(out / "ground_truth.npz") as truth, np.load(result) as tri:
        error_m = np.linalg.norm(tri["points3d"] - truth["points3d"], axis=-1)
        n_views = np.isfinite(truth["points2d"][..., 0]).sum(axis=1)
    # Ground truth is noise-free, so every landmark seen by two views comes back exactly
    # (micrometres: float32 scoring, then a float64 refit).
    seen = n_views >= 2
    assert seen.mean() > 0.9
    assert np.nanmax(error_m[seen]) < 1e-4
