"""``oms pose-worker``: the pose model over one host's live tap; sends 2D detections only."""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys

from global_server.cli.errors import CommandError
from global_server.cli.live_pose_setup import load_rig_and_calibration, number, run_then_report

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pose-worker",
        help="run the pose model on a host's live tap and send 2D detections",
        description="Read the live tap of HOST's cameras, crop each view around the animal "
        "(the last pose of the pose stream, or the foreground centroid when tracking is lost), "
        "run the ONNX pose model on every view of a trigger index as one batch with the best "
        "ONNX Runtime provider installed, and push the 2D detections to the pose server "
        "(docs/detections.md). A worker that falls behind drops whole trigger indices.",
    )
    add = parser.add_argument
    add("--rig", required=True, type=pathlib.Path, metavar="RIG.toml", help="the rig file")
    add("--host", required=True, metavar="NAME", help="the [[host]] whose cameras to read")
    add(
        "--model",
        type=pathlib.Path,
        metavar="M.onnx",
        help="pose model (default: the shipped demo model)",
    )
    add("--threads", default="1", metavar="T", help="ONNX Runtime intra-op threads (>= 1)")
    add("--provider", metavar="P", help="force an ONNX Runtime provider: tensorrt, cuda or cpu")
    add(
        "--detections",
        metavar="ENDPOINT",
        help="the pose server's detections socket "
        "(default: the rig's pose_stream endpoint with the port + 1)",
    )
    add(
        "--pose-stream",
        metavar="ENDPOINT",
        help="where to read the last pose for tracking (default: the rig's pose_stream endpoint)",
    )
    add("--no-tracking", action="store_true", help="crop from the foreground masks only")
    add("--tap-prefix", metavar="P", help="live tap name prefix (default: the local server's, oms-HOST)")
    add("--tap-dir", default="/dev/shm", metavar="DIR", help="live tap folder")
    add(
        "--assemble-ms",
        default="15",
        metavar="MS",
        help="after a trigger index's first frame, how long to wait for its other cameras",
    )
    add(
        "--max-behind",
        default="2",
        metavar="N",
        help="trigger indices the worker may lag "
        "before it drops the backlog and jumps to the newest",
    )
    add("--count", metavar="N", help="stop after N trigger indices (tests, benchmarks)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from inference.live.endpoints import connect_address, detections_endpoint
    from inference.model import DEMO_MODEL_PATH, ModelContractError
    from inference.workers import PoseWorker, WorkerConfig, best_providers, host_cameras

    rig_file, rig = load_rig_and_calibration(args.rig)
    host_names = [h.name for h in rig_file.hosts]
    if args.host not in host_names:
        raise CommandError(
            f"--host {args.host!r} is not a [[host]] of {rig_file.path}; hosts: {', '.join(host_names)}"
        )
    names = [c.name for c in rig_file.cameras_on(args.host)]
    if not names:
        raise CommandError(f"--host {args.host!r} has no cameras in {rig_file.path}")
    model = args.model or DEMO_MODEL_PATH
    if not model.is_file():
        which = f"--model {model}" if args.model else f"the shipped demo model {model}"
        raise CommandError(f"{which} does not exist")
    try:
        providers = best_providers(args.provider)
        detections = args.detections or detections_endpoint(
            rig_file.endpoints.pose_stream, for_connect=True
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    pose_stream = (
        None
        if args.no_tracking
        else connect_address(args.pose_stream or rig_file.endpoints.pose_stream)
    )
    config = WorkerConfig(
        host=args.host,
        cameras=host_cameras(list(rig), names, args.host),
        model_path=model,
        detections_endpoint=detections,
        pose_stream_endpoint=pose_stream,
        tap_prefix=args.tap_prefix,
        tap_directory=args.tap_dir,
        threads=number(args.threads, "--threads", minimum=1, integer=True),
        providers=tuple(providers),
        assemble_ms=number(args.assemble_ms, "--assemble-ms", minimum=0.1),
        max_behind=number(args.max_behind, "--max-behind", minimum=0, integer=True),
    )
    count = None if args.count is None else number(args.count, "--count", minimum=1, integer=True)
    try:
        worker = PoseWorker(config)
    except ModelContractError as exc:
        raise CommandError(str(exc)) from None
    print(
        f"pose-worker {args.host}: {len(names)} cameras, model {model.name} "
        f"({worker.model.input_size} px) on {worker.provider}, detections to {detections}",
        file=sys.stderr,
        flush=True,
    )
    run_then_report(
        worker,
        lambda: worker.run(max_indices=count),
        lambda s: f"pose-worker {args.host}: {s.processed} trigger indices sent, {s.dropped} dropped "
        f"(fell behind), {s.incomplete} with cameras missing, {s.overwritten} views overwritten, "
        f"{s.send_dropped} messages not sent",
    )
    return 0
