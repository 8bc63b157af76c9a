"""The pose machines in torch, their ONNX export, and training with resume (``train`` extra)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import onnx
import pytest
import torch

from global_server.cli import main
from inference.model.export import export_onnx, torch_vs_onnxruntime
from inference.model.networks import PoseMachine, count_cost, demo_config, faithful_cpm_config
from inference.model.runtime import PoseModel
from inference.model.studio_data import StudioCropSpec, studio_crop_batches
from inference.model.train import TrainingRecipe, export_checkpoint, train
from inference.model.training_set import write_training_set

TINY_NET = dataclasses.replace(demo_config().scaled(0.25, n_stages=2), input_size=32)


def test_faithful_cpm_cost_is_the_papers():
    gflop, params = count_cost(faithful_cpm_config())
    # VGG-19 front end to conv4_7_CPM 44.7 GMAC + 5 stages of 8.75 GMAC, x 2 FLOP per MAC
    assert gflop == pytest.approx(176.70, abs=0.01)
    assert params == 29_819_540


def test_faithful_cpm_has_six_supervised_stages_of_46_by_46_by_14_maps():
    net = PoseMachine(faithful_cpm_config().scaled(0.125)).eval()
    with torch.no_grad():
        beliefs = net(torch.zeros(1, 3, 368, 368))
    assert [tuple(b.shape) for b in beliefs] == [(1, 14, 46, 46)] * 6


def test_reduced_faithful_cpm_exports_to_onnx_that_matches_torch(tmp_path):
    torch.manual_seed(0)
    net = PoseMachine(faithful_cpm_config().scaled(0.0625, n_stages=3))
    path = tmp_path / "cpm.onnx"
    export_onnx(net, path, crop_scale=1.3)
    onnx.checker.check_model(onnx.load(path), full_check=True)
    model = PoseModel.load(path)
    assert model.input_size == 368 and model.contract.metadata["stages"] == "3"
    images = np.random.default_rng(0).normal(size=(2, 3, 368, 368)).astype(np.float32)
    assert torch_vs_onnxruntime(net, path, images) < 1e-4
    assert model.session.run(None, {"image": images})[0].shape == (2, 14, 46, 46)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"^backbone strides must multiply to 8, got 4$"):
        dataclasses.replace(demo_config(), backbone=demo_config().backbone[:4])
    with pytest.raises(ValueError, match=r"^input_size must be a multiple of 8, got 100$"):
        dataclasses.replace(demo_config(), input_size=100)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    spec = StudioCropSpec(
        crop_size=32, n_groups=1, scenes_per_group=1, frames_per_scene=3, scene_frames=20,
        cameras_per_group=6, downscale=4, seed=5,
    )  # fmt: skip
    directory = tmp_path_factory.mktemp("crops")
    write_training_set(directory, studio_crop_batches(spec))
    return directory


def _outputs(path):
    crops = np.random.default_rng(1).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    return PoseModel.load(path).heatmaps(crops)


def test_training_resumed_from_its_checkpoint_equals_an_uninterrupted_run(tmp_path, tiny_set):
    recipe = TrainingRecipe(steps=4, batch_size=4, checkpoint_every=2, warmup_steps=1)
    whole = train(tiny_set, tmp_path / "a.onnx", recipe, config=TINY_NET, progress=False)
    assert whole.steps == 4 and whole.torch_vs_ort_max_abs < 1e-4
    record = json.loads((tmp_path / "a.onnx.training.json").read_text())
    assert record["steps"] == 4 and record["recipe"]["seed"] == 0 and "machine" in record
    first = train(
        tiny_set, tmp_path / "b.onnx", recipe, config=TINY_NET, progress=False, stop_after=3
    )
    assert first is None and not (tmp_path / "b.onnx").exists()
    early = export_checkpoint(tiny_set, tmp_path / "b.onnx", tmp_path / "b.onnx.ckpt")
    assert early.steps == 3 and early.record["steps_planned"] == 4
    assert PoseModel.load(tmp_path / "b.onnx").input_size == 32
    rest = train(
        tiny_set, tmp_path / "b.onnx", recipe, config=TINY_NET, progress=False, resume=True
    )
    assert rest.steps == 4
    np.testing.assert_array_equal(_outputs(tmp_path / "a.onnx"), _outputs(tmp_path / "b.onnx"))


def test_training_refuses_a_mismatched_or_missing_checkpoint(tmp_path, tiny_set):
    recipe = TrainingRecipe(steps=2, batch_size=4, checkpoint_every=1, warmup_steps=1)
    out = tmp_path / "m.onnx"
    with pytest.raises(ValueError, match=rf"^--resume: no checkpoint at {out}\.ckpt$"):
        train(tiny_set, out, recipe, config=TINY_NET, progress=False, resume=True)
    train(tiny_set, out, recipe, config=TINY_NET, progress=False, stop_after=1)
    with pytest.raises(
        ValueError,
        match=r"a checkpoint .*m\.onnx\.ckpt exists: pass --resume to continue it, or delete it$",
    ):
        train(tiny_set, out, recipe, config=TINY_NET, progress=False)
    other = dataclasses.replace(recipe, learning_rate=1e-3)
    with pytest.raises(
        ValueError,
        match=r"m\.onnx\.ckpt: its recipe is \{'steps': 2, .*'learning_rate': 0\.002.*this run's is "
        r"\{'steps': 2, .*'learning_rate': 0\.001",
    ):
        train(tiny_set, out, other, config=TINY_NET, progress=False, resume=True)
    with pytest.raises(ValueError, match=r"^--steps 1: the checkpoint .*m\.onnx\.ckpt is already at "
                                         r"step 1; to extend its run pass more steps than that$"):
        train(tiny_set, out, dataclasses.replace(recipe, steps=1), config=TINY_NET, progress=False,
              resume=True)


def test_a_finished_run_is_extended_to_more_steps_and_its_record_says_so(tmp_path, tiny_set):
    recipe = TrainingRecipe(steps=2, batch_size=4, checkpoint_every=1, warmup_steps=1)
    out = tmp_path / "m.onnx"
    train(tiny_set, out, recipe, config=TINY_NET, progress=False)
    before = _outputs(out)
    longer = dataclasses.replace(recipe, steps=4)
    report = train(tiny_set, out, longer, config=TINY_NET, progress=False, resume=True)
    assert report.steps == 4 and report.record["steps_planned"] == 4
    assert report.record["extended"] == [{"from_steps": 2, "at_step": 2, "to_steps": 4}]
    assert not np.array_equal(before, _outputs(out))  # it trained on from the checkpoint
    again = train(tiny_set, out, dataclasses.replace(recipe, steps=5), config=TINY_NET,
                  progress=False, resume=True)
    assert [e["to_steps"] for e in again.record["extended"]] == [4, 5] and again.steps == 5


def test_cli_train_refuses_bad_arguments(tmp_path, capsys):
    assert main(["model", "train", "--out", str(tmp_path / "m.txt"), "--data", str(tmp_path)]) == 2
    assert (
        capsys.readouterr().err
        == f"oms model: error: --out must name an .onnx file, got '{tmp_path / 'm.txt'}'\n"
    )
    assert main(["model", "train", "--out", str(tmp_path / "m.onnx"), "--steps", "0"]) == 2
    assert capsys.readouterr().err == "oms model: error: --steps must be an integer >= 1, got 0\n"
    assert (
        main(["model", "train", "--out", str(tmp_path / "m.onnx"), "--data", str(tmp_path / "x")])
        == 2
    )
    assert (
        capsys.readouterr().err == f"oms model: error: --data {tmp_path / 'x'} is not a directory\n"
    )


def test_a_resumed_run_may_change_how_often_it_saves_and_its_threads(tmp_path, tiny_set):
    recipe = TrainingRecipe(steps=4, batch_size=4, checkpoint_every=4, warmup_steps=1)
    whole = train(tiny_set, tmp_path / "a.onnx", recipe, config=TINY_NET, progress=False)
    train(tiny_set, tmp_path / "b.onnx", recipe, config=TINY_NET, progress=False, stop_after=2)
    # what the CLI passes on --resume: its own checkpoint interval and thread count
    other = dataclasses.replace(recipe, checkpoint_every=1, threads=2)
    rest = train(tiny_set, tmp_path / "b.onnx", other, config=TINY_NET, progress=False, resume=True)
    assert rest.steps == 4 and whole.steps == 4
    np.testing.assert_allclose(_outputs(tmp_path / "a.onnx"), _outputs(tmp_path / "b.onnx"), atol=1e-5)


def test_the_cli_reports_training_input_problems_as_operator_errors(tmp_path, tiny_set, capsys):
    out = tmp_path / "m.onnx"
    argv = ["model", "train", "--data", str(tiny_set), "--out", str(out), "--quiet"]
    assert main([*argv, "--resume"]) == 2  # the CLI's batch of 32 is more than the set holds
    assert capsys.readouterr().err == f"oms model: error: {tiny_set}: 18 crops, fewer than one batch of 32\n"
    assert main([*argv, "--export-checkpoint"]) == 2
    assert capsys.readouterr().err == f"oms model: error: no checkpoint at {out}.ckpt\n"
