"""``oms infer``: pose for a recorded session (ring buffer folder or archive), and merging shards.

``oms infer SESSION_DIR --model M.onnx -o POSES.npz [--csv POSES.csv] [--shard I/N]
[--calibration CAL.toml] [--refine] [--chunk-size N]`` runs the pose model over every
trigger index of the session (or of shard I of N: a contiguous trigger-index range),
triangulates, optionally refines, and writes POSES.npz (and anipose ``pose-3d`` CSVs).
It is resumable: finished chunks are kept in ``POSES.npz.partial/`` and a rerun of the
same command skips them.

``oms infer merge SHARD.npz... -o POSES.npz [--csv POSES.csv]`` joins shards 1..N of one
run into what the unsharded run writes. Formats: docs/infer.md.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from acquisition.manifest import MANIFEST_FILE, sha256_of
from global_server.cli.errors import CommandError, operator_input
from global_server.cli.progress import add_quiet_option, progress_bar
from inference.geometry import Rig
from inference.offline import (
    DEFAULT_CHUNK_SIZE,
    Checkpoint,
    InferInputError,
    InferSettings,
    MergeError,
    ModelDetector,
    PosesFileError,
    SessionFrames,
    checkpoint_folder,
    merge_shards,
    parse_shard,
    plan,
    run,
    run_identity,
    save_npz,
    write_anipose_csv,
)
from inference.offline.poses import csv_paths

MERGE_WORD = "merge"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "infer",
        help="pose for a recorded session (resumable, shardable); 'infer merge' joins shards",
        description=(
            "oms infer SESSION_DIR --model M.onnx -o POSES.npz: pose for every trigger index of a "
            "recorded session. oms infer merge SHARD.npz... -o POSES.npz: join the outputs of "
            "--shard 1/N .. N/N. (A session folder named 'merge' is given as ./merge.)"
        ),
    )
    parser.add_argument("paths", nargs="+", metavar="PATH",
                        help="the session folder, or 'merge' and the shard outputs")  # fmt: skip
    parser.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="POSES.npz",
                        help="the poses file to write (never over an existing file)")  # fmt: skip
    parser.add_argument("--csv", type=pathlib.Path, metavar="POSES.csv",
                        help="also write anipose's pose-3d CSV (one per animal)")  # fmt: skip
    parser.add_argument(
        "--model", type=pathlib.Path, metavar="M.onnx", help="the pose model (ONNX contract)"
    )
    parser.add_argument("--calibration", type=pathlib.Path, metavar="CAL.toml",
                        help="calibration (default: the one the session's session-manifest.json names, "
                             "if its sha256 still matches)")  # fmt: skip
    parser.add_argument(
        "--shard", metavar="I/N", help="do only shard I of N (a trigger-index range)"
    )
    parser.add_argument(
        "--refine", action="store_true", help="refine each chunk as a sequence (limbs, smoothness)"
    )
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, metavar="N",
                        help="trigger indices a chunk (the unit of resuming and sharding; tracking restarts per chunk)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads")
    add_quiet_option(parser)
    parser.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if args.paths[0] == MERGE_WORD:
        return merge_main(args)
    if len(args.paths) != 1:
        raise CommandError(
            f"infer takes one SESSION_DIR, got {len(args.paths)}: {' '.join(args.paths)}"
        )
    if args.model is None:
        raise CommandError("infer needs --model M.onnx")
    _check_outputs(args)
    shard = _shard(args.shard)
    with operator_input("--chunk-size: "):
        settings = InferSettings(chunk_size=args.chunk_size, refine=args.refine)
    session = pathlib.Path(args.paths[0])
    if not session.is_dir():
        raise CommandError(f"session folder {session} does not exist")
    calibration_path = args.calibration or _recorded_calibration(session)
    with operator_input(f"{calibration_path}: "):
        rig = Rig.load(calibration_path)
    with operator_input():
        from inference.model import PoseModel

        model = PoseModel.load(args.model, threads=args.threads, providers=_providers())
    try:
        with SessionFrames(session, rig) as frames:
            the_plan = plan(frames, shard, settings.chunk_size)
            sources = {
                "model_sha256": sha256_of(args.model),
                "calibration_sha256": sha256_of(calibration_path),
            }
            identity = run_identity(frames, the_plan, settings, sources)
            checkpoint = Checkpoint(checkpoint_folder(args.output), identity)
            with progress_bar(the_plan.n_indices, f"infer {session.name} {shard}", unit="index",
                              quiet=args.quiet) as bar:  # fmt: skip
                table = run(
                    frames, ModelDetector(model), the_plan, settings, checkpoint, bar.update
                )
    except InferInputError as exc:
        raise CommandError(str(exc)) from exc
    _write(table, args)
    checkpoint.remove()
    return 0


def merge_main(args: argparse.Namespace) -> int:
    for option in ("model", "calibration", "shard"):
        if getattr(args, option) is not None:
            raise CommandError(f"infer merge takes no --{option} (it joins finished shard outputs)")
    if len(args.paths) < 2:
        raise CommandError(
            "infer merge needs the shard outputs: oms infer merge SHARD.npz... -o POSES.npz"
        )
    _check_outputs(args)
    try:
        table = merge_shards([pathlib.Path(p) for p in args.paths[1:]])
    except (MergeError, PosesFileError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    _write(table, args)
    return 0


def _write(table, args: argparse.Namespace) -> None:
    save_npz(table, args.output)
    if args.csv is not None:
        write_anipose_csv(table, args.csv)


def _check_outputs(args: argparse.Namespace) -> None:
    if args.output.exists():
        raise CommandError(f"output {args.output} exists; remove it or choose another path")
    if args.csv is not None:
        for path in csv_paths(args.csv, 1):
            if path.exists():
                raise CommandError(f"CSV output {path} exists; remove it or choose another path")


def _shard(text: str | None):
    if text is None:
        return parse_shard("1/1")
    with operator_input("--shard: "):
        return parse_shard(text)


def _recorded_calibration(session: pathlib.Path) -> pathlib.Path:
    manifest = session / MANIFEST_FILE
    try:
        recorded = json.loads(manifest.read_text()).get("calibration")
    except (OSError, ValueError):
        recorded = None
    if not recorded:
        raise CommandError(
            f"{session}: no calibration recorded in {MANIFEST_FILE}; pass --calibration CAL.toml"
        )
    path = pathlib.Path(recorded["path"])
    if not path.is_file():
        raise CommandError(
            f"{session}: the recorded calibration {path} does not exist; pass --calibration CAL.toml"
        )
    if sha256_of(path) != recorded.get("sha256"):
        raise CommandError(
            f"{session}: the calibration {path} has changed since the session was recorded (sha256 differs); "
            "pass --calibration CAL.toml"
        )
    return path




def _providers() -> list[str]:
    import onnxruntime as ort

    available = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
