"""``oms demo``: the whole appliance on the built-in simulated studio (global_server/demo.py)."""

from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys
import time

from global_server.cli.errors import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="run the appliance end to end on the simulated studio",
        description="Start, each in its own process, the 33120A emulator (its pulses on the simulated "
        "TTL wire), the global server, two local servers with simulated cameras rendering a synthetic "
        "macaque, the pose workers and the pose server; record one session through 'oms session start', "
        "score every published pose against the ground truth, and write a report and a picture. "
        "Every process it started is stopped when it ends or on Ctrl-C.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add = parser.add_argument
    add("--cameras", type=int, default=8, metavar="N", help="simulated cameras (2..62), split over two hosts")
    add("--rate", type=float, default=5.0, metavar="HZ", help="trigger rate")
    add("--duration", type=float, default=10.0, metavar="S", help="session length (pulses = S x HZ)")
    add("--out", type=pathlib.Path, default=pathlib.Path("oms-demo"), metavar="DIR",
        help="folder for the rig, the recordings, the logs, the report and the picture")
    add("--json", type=pathlib.Path, default=None, metavar="PATH",
        help="also write the report here (default: DIR/demo-report.json only)")
    add("--downscale", type=int, default=2, metavar="F",
        help="shrink the studio's 1280x1024 cameras F times (1: full size; 2: 640x512)")
    add("--no-refine", action="store_true", help="publish the triangulation without the causal refiner")
    add("--seed", type=int, default=0, help="the synthetic scene's seed")
    add("--quiet", action="store_true", help="no live status line")
    parser.set_defaults(func=run)


def _status_printer(quiet: bool):
    tty = sys.stderr.isatty()
    last = [0.0, ""]

    def show(line: str) -> None:
        if quiet:
            return
        if tty:
            print(f"\r\x1b[K{line}", end="", file=sys.stderr, flush=True)
        elif time.monotonic() - last[0] > 5.0 and line != last[1]:  # a log, not a redraw
            print(line, file=sys.stderr, flush=True)
            last[0], last[1] = time.monotonic(), line

    def end() -> None:
        if tty and not quiet:
            print(file=sys.stderr)

    return show, end


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1000:.1f} mm"


def run(args: argparse.Namespace) -> int:
    from global_server.demo import REPORT_NAME, DemoConfig, DemoError, run_demo

    if args.seed < 0:
        raise CommandError(f"--seed must be >= 0, got {args.seed!r}")
    if args.out.exists() and not args.out.is_dir():
        raise CommandError(f"--out {args.out} exists and is not a folder")
    try:
        config = DemoConfig(args.out, cameras=args.cameras, rate_hz=args.rate, duration_s=args.duration,
                            scene_seed=args.seed, downscale=args.downscale, refine=not args.no_refine)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    show, end = _status_printer(args.quiet)
    signal.signal(signal.SIGTERM, _interrupt)  # a SIGTERM stops the studio as Ctrl-C does
    print(f"oms demo: {config.cameras} cameras on 2 local servers, {config.rate_hz:g} Hz for "
          f"{config.duration_s:g} s ({config.pulses} pulses); every part in its own process, in {args.out}",
          file=sys.stderr, flush=True)
    try:
        report = run_demo(config, show)
    except DemoError as exc:
        end()
        raise CommandError(f"the demo stopped: {exc}") from None
    except KeyboardInterrupt:
        end()
        print("oms demo: interrupted; every process it started is stopped", file=sys.stderr)
        return 130
    end()
    text = json.dumps(report, indent=2) + "\n"
    paths = [args.out / REPORT_NAME] + ([args.json] if args.json else [])
    from inference.geometry.atomic_write import write_text_atomic

    for path in paths:
        write_text_atomic(path, text)
    lat = report["latency_ms"]
    print(
        f"frames {report['frames_received']}/{report['frames_expected']}, gaps {report['gaps']}, "
        f"trigger indices {report['trigger_indices']}, poses {report['poses_published']} "
        f"({(report['pose_coverage'] or 0) * 100:.0f} %), median 3D error {_mm(report['median_error_m'])}, "
        f"pulse-to-pose latency p50 {lat['p50']} ms / p99 {lat['p99']} ms, "
        f"real-time factor {report['real_time_factor']}"
    )
    print(f"report: {paths[-1] if args.json else paths[0]}")
    if report["picture"]:
        print(f"picture: {report['picture']}")
    return 0
