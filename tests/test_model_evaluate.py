"""Held-out evaluation: PCK (strict and swap-agnostic), the 3D path, and the CLI (no torch)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from acquisition.studio import scene_ground_truth, simulate_scene
from global_server.cli import main
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.model.evaluate import (
    Detections,
    HeldOutSpec,
    evaluate_model,
    pixel_errors,
    triangulate_detections,
)
from inference.model.runtime import PoseModel
from tests.model_onnx_helpers import bright_spot_model

RIGHT_HAND, LEFT_HAND = MACAQUE.index("right_hand"), MACAQUE.index("left_hand")


def _perfect_detections(n_frames: int = 4) -> tuple[Detections, object]:
    rig = studio_rig(8)
    scene = simulate_scene(n_frames * 10, seed=11)
    scene = dataclasses.replace(scene, points3d=scene.points3d[::10], actions=scene.actions[::10])
    truth2d, visible = scene_ground_truth(scene, rig)
    truth2d, visible = truth2d[:, :, 0], visible[:, :, 0]
    diagonal = np.hypot(*(np.nanmax(truth2d, axis=2) - np.nanmin(truth2d, axis=2)).T).T
    detections = Detections(
        points2d=truth2d.copy(),
        confidence=np.full(visible.shape, 0.9),  # an oracle: occluded landmarks too
        truth2d=truth2d,
        visible=visible,
        diagonal_px=diagonal,
        truth3d=scene.points3d[:, 0],
    )
    return detections, rig


def test_perfect_detections_score_one_and_triangulate_to_the_truth():
    d, rig = _perfect_detections()
    strict, agnostic = pixel_errors(d)
    assert np.nanmax(strict) < 1e-9 and np.nanmax(agnostic) < 1e-9
    points3d, result = triangulate_detections(d, rig, HeldOutSpec(), resolve_swaps=True)
    error = np.linalg.norm(points3d - d.truth3d, axis=-1)
    assert np.nanmedian(error) < 1e-3 and not result.swapped.any()


def test_swapped_hands_fail_strictly_pass_swap_agnostically_and_are_resolved_in_3d():
    d, rig = _perfect_detections(12)
    swapped = d.points2d.copy()
    far = np.linalg.norm(d.truth2d[..., RIGHT_HAND, :] - d.truth2d[..., LEFT_HAND, :], axis=-1)
    candidates = (
        d.visible[..., RIGHT_HAND] & d.visible[..., LEFT_HAND] & (far > 0.1 * d.diagonal_px)
    )
    views = candidates & (np.cumsum(candidates, axis=1) <= 2)  # <= 2 of 8 views per frame swap
    both = views
    assert views.sum() >= 2
    swapped[views, RIGHT_HAND], swapped[views, LEFT_HAND] = (
        d.points2d[views, LEFT_HAND],
        d.points2d[views, RIGHT_HAND],
    )
    bad = dataclasses.replace(d, points2d=swapped)
    strict, agnostic = pixel_errors(bad)
    limit = 0.1 * d.diagonal_px
    assert np.all(strict[both, RIGHT_HAND] > limit[both])
    assert np.nanmax(agnostic) < 1e-9
    resolved, result = triangulate_detections(bad, rig, HeldOutSpec(), resolve_swaps=True)
    _, raw = triangulate_detections(bad, rig, HeldOutSpec(), resolve_swaps=False)
    err_resolved = np.linalg.norm(resolved - d.truth3d, axis=-1)[:, [RIGHT_HAND, LEFT_HAND]]
    assert np.nanmedian(err_resolved) < 1e-3
    assert result.swapped[..., RIGHT_HAND].any()
    hands = [RIGHT_HAND, LEFT_HAND]  # without resolution the swapped views are only outliers
    assert result.n_inliers[:, hands].sum() > raw.n_inliers[:, hands].sum()


def test_evaluate_model_reports_every_figure_of_the_issue(tmp_path):
    path = tmp_path / "spot.onnx"
    path.write_bytes(bright_spot_model(32))
    spec = HeldOutSpec(n_sequences=1, frames_per_sequence=2, n_cameras=4, downscale=8)
    report = evaluate_model(PoseModel.load(path), spec)
    for key in ("pck_strict", "pck_swap_agnostic", "per_landmark_median_error_m"):
        assert set(report[key]) == set(MACAQUE.landmarks)
    assert report["views_evaluated"] > 0 and report["input_size"] == 32
    # every landmark is seen in this seeded held-out set: each has a PCK to check
    assert None not in report["pck_strict"].values()
    for name, value in report["pck_strict"].items():
        assert 0.0 <= value <= report["pck_swap_agnostic"][name] <= 1.0
    assert "median_error_m" in report and "without_swap_resolution" in report
    assert (
        report["goals"]["pck_limbs_strict_ge_0.75"] is False
    )  # a bright-spot finder is no pose model
    json.dumps(report)


def test_held_out_spec_refuses_bad_values():
    with pytest.raises(ValueError, match=r"^n_sequences must be an integer >= 1, got 0$"):
        HeldOutSpec(n_sequences=0)
    with pytest.raises(ValueError, match=r"^downscale must be 1, 2, 4 or 8, got 3$"):
        HeldOutSpec(downscale=3)


def test_cli_info_prints_the_contract_and_refuses_a_broken_model(tmp_path, capsys):
    good = tmp_path / "spot.onnx"
    good.write_bytes(bright_spot_model(32))
    assert main(["model", "info", str(good), "--json"]) == 0
    fields = json.loads(capsys.readouterr().out)
    assert fields["input"] == "image float32 N x 3 x 32 x 32"
    assert fields["output"] == "heatmaps float32 N x 14 x 4 x 4 (channel 13 background)"
    assert fields["mono"] == "replicate" and fields["gflop_per_crop"] == "not recorded"
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(bright_spot_model(32, metadata={"pixel_order": "RBG"}))
    assert main(["model", "info", str(broken)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"oms model: error: the model breaks the pose-model contract: {broken}: "
        "model metadata 'pixel_order' must be one of RGB, BGR, got 'RBG'\n"
    )
    assert main(["model", "info", str(tmp_path / "none.onnx")]) == 2
    assert (
        capsys.readouterr().err
        == f"oms model: error: model {tmp_path / 'none.onnx'} does not exist\n"
    )


def test_cli_evaluate_writes_the_json_report(tmp_path, capsys):
    model = tmp_path / "spot.onnx"
    model.write_bytes(bright_spot_model(32))
    out = tmp_path / "report.json"
    argv = ["model", "evaluate", str(model), "--json", str(out), "--sequences", "1"]
    assert main([*argv, "--frames", "1", "--downscale", "8", "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == report
    assert report["held_out"]["downscale"] == 8
    assert main([*argv, "--frames", "0"]) == 2
    assert capsys.readouterr().err == "oms model: error: --frames must be an integer >= 1, got 0\n"
    assert main([*argv, "--downscale", "3"]) == 2
    assert capsys.readouterr().err == "oms model: error: --downscale must be 1, 2, 4 or 8, got 3\n"
