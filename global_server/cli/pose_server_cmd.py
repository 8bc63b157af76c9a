"""``oms pose-server``: detections from every worker -> triangulated poses on the pose stream."""

from __future__ import annotations

import argparse
import pathlib
import sys

from global_server.cli.errors import CommandError
from global_server.cli.live_pose_setup import load_rig_and_calibration, number, run_then_report


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pose-server",
        help="triangulate the workers' detections and publish the pose stream",
        description="Gather the 2D detections of each trigger index from every pose worker "
        "with a deadline, triangulate them (RANSAC, left/right resolution, causal refinement) "
        "and publish one pose per trigger index on the rig's pose_stream endpoint "
        "(docs/pose-stream.md), also when some views are late or missing.",
    )
    add = parser.add_argument
    add("--rig", required=True, type=pathlib.Path, metavar="RIG.toml", help="the rig file")
    add(
        "--detections",
        metavar="ENDPOINT",
        help="socket to bind for the workers' detections "
        "(default: the pose_stream endpoint with the port + 1)",
    )
    add(
        "--pose-stream",
        metavar="ENDPOINT",
        help="socket to bind for the pose stream (default: the rig's pose_stream endpoint)",
    )
    add("--session", default="", metavar="NAME", help="session name the poses carry")
    add(
        "--deadline-ms",
        default="30",
        metavar="MS",
        help="after a trigger index's first detections, how long to wait for the other workers",
    )
    add(
        "--worker-timeout",
        default="1.0",
        metavar="S",
        help="a worker silent this long is not waited for",
    )
    add(
        "--no-refine",
        action="store_true",
        help="publish the triangulation without the causal refiner",
    )
    add(
        "--lag-frames",
        default="0",
        metavar="N",
        help="causal refiner lag: each pose waits for N "
        "later frames (smoother, N frame periods later)",
    )
    add(
        "--timings",
        type=pathlib.Path,
        metavar="PATH",
        help="append one JSON line of latency breakdown per published pose",
    )
    add("--duration", metavar="S", help="stop after S seconds (tests, benchmarks)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from inference.geometry import warm_up
    from inference.live.endpoints import detections_endpoint
    from inference.live.pose_server import PoseServer, PoseServerConfig
    from inference.stream import file_digest

    rig_file, rig = load_rig_and_calibration(args.rig)
    pose_stream = args.pose_stream or rig_file.endpoints.pose_stream
    try:
        detections = args.detections or detections_endpoint(pose_stream, for_connect=False)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    config = PoseServerConfig(
        rig=rig,
        detections_endpoint=detections,
        pose_stream_endpoint=pose_stream,
        session=args.session,
        deadline_ms=number(args.deadline_ms, "--deadline-ms", minimum=0.1),
        worker_timeout_s=number(args.worker_timeout, "--worker-timeout", minimum=0.01),
        refine=not args.no_refine,
        lag_frames=number(args.lag_frames, "--lag-frames", minimum=0, integer=True),
        rig_digest=file_digest(rig_file.path),
        calibration_digest=file_digest(rig_file.calibration),
        timings_path=args.timings,
    )
    duration = None if args.duration is None else number(args.duration, "--duration", minimum=0.0)
    warm_up()
    if config.refine:  # the refiner's kernels too: a fresh install compiles them for seconds
        from inference.geometry.causal_refine import warm_up_refiner

        warm_up_refiner()
    try:
        server = PoseServer(config)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    print(
        f"pose-server: {len(rig)} cameras, detections on {server.detections_endpoint}, "
        f"poses on {server.pose_stream_endpoint}",
        file=sys.stderr,
        flush=True,
    )
    run_then_report(
        server,
        lambda: server.run(duration_s=duration),
        lambda s: f"pose-server: {s.published} poses published ({s.complete} complete, {s.partial} with "
        f"workers missing), {s.late} late reports, {s.malformed} malformed messages, "
        f"{s.indices_missing} trigger indices no worker reported; dropped by workers that fell "
        f"behind: {', '.join(f'{h} {n}' for h, n in s.worker_dropped.items()) or 'none reported'}",
    )
    return 0
