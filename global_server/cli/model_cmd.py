"""``oms model``: train, evaluate and describe pose models (the ONNX contract of DESIGN.md).

``train`` needs the ``train`` extra (torch, onnx); ``evaluate`` and ``info`` need only
ONNX Runtime. Without a model argument, ``evaluate`` and ``info`` use the shipped demo model.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

from global_server.cli.errors import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "model",
        help="train, evaluate and describe pose models",
        description="Pose models: ONNX, input 'image' N x 3 x S x S, output 'heatmaps' "
        "N x 14 x S/8 x S/8 (see docs/model.md).",
    )
    actions = parser.add_subparsers(dest="model_command", metavar="ACTION")
    actions.required = True

    train = actions.add_parser(
        "train",
        help="train the demo pose model and export it to ONNX",
        description="Train the demo pose machine on a crop training set (docs/model.md) and "
        "write M.onnx, M.onnx.training.json and the checkpoint M.onnx.ckpt. Without --data, "
        "the crops are rendered from the simulated studio into M.data/ first.",
    )
    add = train.add_argument
    add("--out", required=True, type=pathlib.Path, metavar="M.onnx", help="model to write")
    add("--data", type=pathlib.Path, metavar="DIR", help="training set (manifest.json + shards)")
    add("--steps", default="3000", metavar="N", help="optimiser steps of 32 crops (>= 1)")
    add("--seed", default="0", metavar="S", help="seed of initialisation and batches (>= 0)")
    add(
        "--groups",
        default="120",
        metavar="G",
        help="without --data: looks/camera sets to render (>= 1)",
    )
    add("--threads", default="1", metavar="T", help="torch threads (>= 1)")
    add("--resume", action="store_true", help="continue from the checkpoint; with more --steps than it planned, extend its run (a warm restart of the learning-rate schedule, recorded)")
    add(
        "--export-checkpoint",
        action="store_true",
        help="write M.onnx from the checkpoint as it stands (a run cut short), no training",
    )
    add("--checkpoint", type=pathlib.Path, metavar="PATH", help="checkpoint (default M.onnx.ckpt)")
    add("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=run_train)

    evaluate = actions.add_parser(
        "evaluate",
        help="held-out PCK and 3D error through the triangulator (simulated studio)",
        description="Evaluate a pose model on held-out simulated sequences seen by the 8 "
        "cameras of the studio rig: PCK@0.1 per landmark (strict and swap-agnostic) and "
        "the 3D error after triangulation with left/right swap resolution.",
    )
    add = evaluate.add_argument
    add(
        "model",
        nargs="?",
        type=pathlib.Path,
        metavar="M.onnx",
        help="default: the shipped demo model",
    )
    add("--json", type=pathlib.Path, metavar="PATH", help="also write the report as JSON")
    add("--sequences", default="4", metavar="N", help="held-out sequences (>= 1)")
    add("--frames", default="15", metavar="F", help="frames per sequence, 1/3 s apart (>= 1)")
    add("--threads", default="1", metavar="T", help="ONNX Runtime threads (>= 1)")
    add(
        "--downscale",
        default="1",
        metavar="K",
        help="render 1, 2, 4 or 8 times smaller (quick looks; figures use 1)",
    )
    add("--quiet", action="store_true", help="no progress bar")
    evaluate.set_defaults(func=run_evaluate)

    info = actions.add_parser(
        "info",
        help="contract fields, metadata and cost of a pose model",
        description="Check a model against the pose-model contract and print its fields.",
    )
    info.add_argument(
        "model",
        nargs="?",
        type=pathlib.Path,
        metavar="M.onnx",
        help="default: the shipped demo model",
    )
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=run_info)


def _integer(value: str, option: str, minimum: int) -> int:
    try:
        number = int(value)
    except ValueError:
        raise CommandError(f"{option} must be an integer >= {minimum}, got {value!r}") from None
    if number < minimum:
        raise CommandError(f"{option} must be an integer >= {minimum}, got {number}")
    return number


def _model_path(path: pathlib.Path | None) -> pathlib.Path:
    from inference.model import DEMO_MODEL_PATH

    path = DEMO_MODEL_PATH if path is None else path
    if not path.is_file():
        raise CommandError(f"model {path} does not exist")
    return path


def _load(path: pathlib.Path | None, threads: int = 1):
    from inference.model.contract import ModelContractError
    from inference.model.runtime import PoseModel

    try:
        return PoseModel.load(_model_path(path), threads=threads)
    except ModelContractError as exc:
        raise CommandError(f"the model breaks the pose-model contract: {exc}") from None


def run_train(args: argparse.Namespace) -> int:
    steps = _integer(args.steps, "--steps", 1)
    seed = _integer(args.seed, "--seed", 0)
    groups = _integer(args.groups, "--groups", 1)
    threads = _integer(args.threads, "--threads", 1)
    try:
        from inference.model.train import (
            TrainingInputError,
            TrainingRecipe,
            export_checkpoint,
            train,
        )
    except ImportError as exc:
        raise CommandError(
            f"oms model train needs the 'train' extra (pip install '.[train]'): {exc}"
        ) from None
    if args.out.suffix != ".onnx":
        raise CommandError(f"--out must name an .onnx file, got {str(args.out)!r}")
    data = args.data
    if data is None:
        data = args.out.with_suffix(".data")
        if not (data / "manifest.json").is_file():
            _render_training_set(data, groups, seed, quiet=args.quiet)
    elif not data.is_dir():
        raise CommandError(f"--data {data} is not a directory")
    recipe = TrainingRecipe(steps=steps, seed=seed, threads=threads)
    try:
        if args.export_checkpoint:
            report = export_checkpoint(data, args.out, args.checkpoint)
            print(f"wrote {report.model_path} from the checkpoint at step {report.steps}")
            return 0
        report = train(
            data,
            args.out,
            recipe,
            checkpoint=args.checkpoint,
            resume=args.resume,
            progress=not args.quiet and sys.stderr.isatty(),
        )
    except TrainingInputError as exc:
        raise CommandError(str(exc)) from None
    if report is None:  # pragma: no cover - the CLI never stops early
        raise CommandError("training stopped before its last step")
    print(
        f"wrote {report.model_path} after {report.steps} steps in {report.wall_s:.0f} s "
        f"(final loss {report.final_loss:.5f}; torch vs ONNX Runtime max |diff| "
        f"{report.torch_vs_ort_max_abs:.2e})"
    )
    return 0


def _render_training_set(directory: pathlib.Path, groups: int, seed: int, quiet: bool) -> None:
    from tqdm import tqdm

    from inference.model.studio_data import StudioCropSpec, studio_crop_batches
    from inference.model.training_set import write_training_set

    spec = StudioCropSpec(n_groups=groups, seed=seed)
    bar = tqdm(
        total=groups, desc="render crops", unit="group", disable=quiet or not sys.stderr.isatty()
    )

    def batches():
        for batch in studio_crop_batches(spec):
            bar.update(1)
            yield batch

    with bar:
        write_training_set(
            directory,
            batches(),
            source={"generator": "inference.model.studio_data", "spec": dataclasses.asdict(spec)},
        )


def run_evaluate(args: argparse.Namespace) -> int:
    from inference.model.evaluate import HeldOutSpec, evaluate_model

    sequences = _integer(args.sequences, "--sequences", 1)
    frames = _integer(args.frames, "--frames", 1)
    model = _load(args.model, _integer(args.threads, "--threads", 1))
    downscale = _integer(args.downscale, "--downscale", 1)
    if downscale not in (1, 2, 4, 8):
        raise CommandError(f"--downscale must be 1, 2, 4 or 8, got {downscale}")
    spec = HeldOutSpec(n_sequences=sequences, frames_per_sequence=frames, downscale=downscale)
    report = evaluate_model(model, spec, progress=not args.quiet and sys.stderr.isatty())
    text = json.dumps(report, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


def run_info(args: argparse.Namespace) -> int:
    model = _load(args.model)
    c = model.contract
    fields = {
        "path": str(model.path),
        "input": f"image float32 N x 3 x {c.input_size} x {c.input_size}",
        "output": f"heatmaps float32 N x 14 x {c.map_size} x {c.map_size} (channel 13 background)",
        "pixel_order": c.pixel_order,
        "mean": list(c.mean),
        "std": list(c.std),
        "mono": c.mono,
        "bayer": c.bayer,
        "crop_scale": c.crop_scale,
        "gflop_per_crop": c.metadata.get("gflop_per_crop", "not recorded"),
        "parameters": c.metadata.get("parameters", "not recorded"),
        "file_mb": round(model.path.stat().st_size / 1e6, 2),
        "metadata": c.metadata,
    }
    if args.json:
        print(json.dumps(fields, indent=2))
    else:
        for key, value in fields.items():
            if key == "metadata":
                print("metadata:")
                for k, v in value.items():
                    print(f"  {k}: {v}")
            else:
                print(f"{key}: {value}")
    return 0
