"""``oms pose``: the live pose stream's clients (``listen``; ``lsl``, an LSL bridge)."""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import re
import sys

from acquisition.rigfile import load_rig_file
from global_server.cli.errors import CommandError
from inference.stream.messages import Pose, StreamMeta, pose_to_json
from inference.stream.subscriber import PoseSubscriber

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5552"  # docs/rig.md's minimal rig
_WILDCARD = re.compile(r"^tcp://(\*|0\.0\.0\.0):")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pose",
        help="live pose stream clients",
        description="Clients of the live 3D pose stream (docs/pose-stream.md).",
    )
    actions = parser.add_subparsers(dest="pose_command", metavar="ACTION")
    actions.required = True
    listen = actions.add_parser(
        "listen",
        help="print the poses of a pose stream",
        description="Subscribe to a pose stream and print each pose: one line per pose, or "
        "one JSON object per line with --json (NaN as null). Bad messages are counted, "
        "logged and skipped; lost messages are counted from the stream's sequence numbers.",
    )
    _endpoint_options(listen)
    listen.add_argument("--count", type=_positive_int, metavar="N", help="stop after N poses (default: run until interrupted)")
    listen.add_argument("--json", action="store_true", help="one JSON object per pose and line")
    listen.add_argument(
        "--timeout", type=_positive_float, metavar="S",
        help="give up (exit 2) when no pose arrives for S seconds (default: wait forever)",
    )
    listen.set_defaults(func=run_listen)
    lsl = actions.add_parser(
        "lsl",
        help="republish a pose stream as a Lab Streaming Layer outlet",
        description="Subscribe to a pose stream and push every pose to an LSL outlet "
        "(type MoCap; needs the 'lsl' extra: pip install 'openmonkeystudio[lsl]').",
    )
    _endpoint_options(lsl)
    lsl.add_argument("--animals", type=_ids, default="0", metavar="ID,ID", help="animal ids to carry, comma-separated")
    lsl.add_argument("--name", default="OpenMonkeyStudio pose", help="the LSL stream name")
    lsl.add_argument("--count", type=_positive_int, metavar="N", help="stop after N poses")
    lsl.set_defaults(func=run_lsl)


def _endpoint_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--endpoint", metavar="E",
        help=f"the pose stream's address (default: the rig's [endpoints] pose_stream with --rig, else {DEFAULT_ENDPOINT}); "
        "a wildcard bind address (tcp://*:PORT) is reached on the loopback",
    )
    parser.add_argument("--rig", type=pathlib.Path, metavar="RIG.toml", help="take the endpoint from this rig file")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number of seconds") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number of seconds")
    return value


def _ids(text: str) -> list[int]:
    try:
        ids = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated animal ids (integers)") from None
    if any(i < 0 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct non-negative animal ids")
    return ids


def resolve_endpoint(args: argparse.Namespace) -> str:
    """The endpoint to connect to: --endpoint, else the rig's pose_stream, else the default."""
    if args.endpoint and args.rig:
        raise CommandError("give --endpoint or --rig, not both")
    if args.endpoint:
        endpoint = args.endpoint
    elif args.rig:
        endpoint = load_rig_file(args.rig).endpoints.pose_stream
    else:
        endpoint = DEFAULT_ENDPOINT
    if not re.fullmatch(r"(tcp://[^\s]+:\d{1,5}|ipc://\S+)", endpoint):
        raise CommandError(f"endpoint {endpoint!r}: expected tcp://HOST:PORT or ipc://PATH")
    return _WILDCARD.sub("tcp://127.0.0.1:", endpoint)


def _open(args: argparse.Namespace) -> PoseSubscriber:
    endpoint = resolve_endpoint(args)
    try:
        return PoseSubscriber(endpoint)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc


def _format_xyz(xyz) -> str:
    if not all(math.isfinite(v) for v in xyz):
        return "-"
    return f"({xyz[0]:+.3f},{xyz[1]:+.3f},{xyz[2]:+.3f})"


def pose_line(pose: Pose, meta: StreamMeta | None) -> str:
    """One human line per pose: index, latency, and per animal the landmarks seen and the neck."""
    meta = meta or StreamMeta()
    latency = pose.latency_ns
    parts = [f"#{pose.trigger_index}", f"session {pose.session or '-'}"]
    if latency is not None:
        parts.append(f"latency {latency / 1e6:.2f} ms")
    root = meta.landmarks.index("neck") if "neck" in meta.landmarks else 0
    for animal in pose.animals:
        seen = int(sum(math.isfinite(v) for v in animal.positions[:, 0]))
        parts.append(
            f"animal {animal.id}: {seen}/{animal.n_landmarks} landmarks, "
            f"{meta.landmarks[root]} {_format_xyz(animal.positions[root])} m"
        )
    if not pose.animals:
        parts.append("no animal")
    return "  ".join(parts)


def _poses(subscriber: PoseSubscriber, count: int | None, timeout_s: float | None):
    n = 0
    while count is None or n < count:
        try:
            yield subscriber.receive(timeout_s)
        except TimeoutError as exc:
            raise CommandError(f"{exc} (is the pose server running and publishing?)") from None
        n += 1


def run_listen(args: argparse.Namespace) -> int:
    with _open(args) as subscriber:
        try:
            for pose in _poses(subscriber, args.count, args.timeout):
                if args.json:
                    line = json.dumps(pose_to_json(pose, (subscriber.meta or StreamMeta()).landmarks), allow_nan=False)
                else:
                    line = pose_line(pose, subscriber.meta)
                print(line, flush=True)
        finally:
            status = subscriber.status()
            if status.lost or status.rejected:
                print(
                    f"oms pose listen: {status.received} poses, {status.lost} lost, {status.rejected} bad messages skipped",
                    file=sys.stderr,
                )
    return 0


def run_lsl(args: argparse.Namespace) -> int:
    from inference.stream.lsl_outlet import LslPoseOutlet  # pylsl is an optional extra

    try:
        outlet = LslPoseOutlet(args.animals, name=args.name)
    except ImportError as exc:
        raise CommandError(str(exc)) from None
    with _open(args) as subscriber, outlet:
        print(f"oms pose lsl: {subscriber.endpoint} -> LSL stream {args.name!r} ({outlet.channel_count} channels)", file=sys.stderr)
        for pose in _poses(subscriber, args.count, None):
            outlet.push(pose)
    return 0
