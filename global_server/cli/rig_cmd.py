"""``oms rig``: check a rig file (RIG.toml) and cross-check it against a calibration."""

from __future__ import annotations

import argparse
import pathlib
from collections.abc import Iterator

from acquisition.rigfile import RigFile, backend_counts, load_rig_file
from global_server.cli.errors import CommandError
from inference.geometry.calibration_file import load_calibration


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "rig", help="check a rig file (RIG.toml)", description="check a rig file (RIG.toml)."
    )
    actions = parser.add_subparsers(dest="rig_command", metavar="ACTION")
    actions.required = True
    check = actions.add_parser(
        "check",
        help="validate a rig file and print a summary",
        description="Validate a rig file, print a summary and check that its camera names "
        "match the calibration (--calibration, else the rig file's 'calibration' key). "
        "Exit status 0 when valid, 2 otherwise.",
    )
    check.add_argument("rig", type=pathlib.Path, metavar="RIG.toml", help="the rig file")
    check.add_argument(
        "--calibration",
        type=pathlib.Path,
        metavar="CAL.toml",
        help="calibration file to cross-check camera names against",
    )
    parser.set_defaults(func=run)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _name_range(names: list[str]) -> str:
    if not names:
        return "none"
    return names[0] if len(names) == 1 else f"{names[0]} .. {names[-1]}"


def summary_lines(rig: RigFile) -> Iterator[str]:
    """The short, human summary ``oms rig check`` prints."""
    yield f"{rig.path}: ok, {_count(len(rig.cameras), 'camera')} on {_count(len(rig.hosts), 'host')}"
    for host in rig.hosts:
        names = [c.name for c in rig.cameras_on(host.name)]
        yield f"  {host.name} ({host.address}): {_count(len(names), 'camera')} ({_name_range(names)})"
    counts = backend_counts(rig)
    yield "backends: " + ", ".join(f"{kind.value} {n}" for kind, n in counts.items())
    trig = rig.trigger
    port = f" port {trig.port}" if trig.port else ""
    yield (
        f"trigger: {trig.device.value} on {trig.host}{port}, {trig.config.rate_hz:g} Hz, "
        f"duty cycle {trig.config.duty_cycle:g}"
    )
    store = rig.storage
    encoding = f"jpeg q{store.jpeg_quality}" if store.encoding.value == "jpeg" else store.encoding.value
    yield f"storage: {store.volume}, {store.mode.value} mode, {encoding}"
    ends = rig.endpoints
    yield f"endpoints: control {ends.control}, telemetry {ends.telemetry}, pose stream {ends.pose_stream}"


def _check(args: argparse.Namespace) -> int:
    rig = load_rig_file(args.rig)
    calibration = args.calibration or rig.calibration
    lines = list(summary_lines(rig))
    if calibration is None:
        lines.append("calibration: none given, camera names not cross-checked")
    else:
        names = [c.name for c in load_calibration(calibration)]
        rig.check_calibration_names(names, f"the calibration {calibration}")
        lines.append(f"calibration: {calibration}: {_count(len(names), 'camera')}, names match")
    print("\n".join(lines))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.rig_command == "check":
        return _check(args)
    raise CommandError(f"unknown rig action {args.rig_command!r}")
