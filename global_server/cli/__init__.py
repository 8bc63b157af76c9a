"""The ``oms`` command line: one subcommand module per part of the appliance.

Each module in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its
subcommand and sets ``func`` on the parser; ``func(args)`` returns the exit status.
User errors are raised as :class:`CommandError` (or any ``ValueError``/``OSError`` from
the layers below) and printed as one line on stderr, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from global_server.cli.errors import CommandError

COMMAND_MODULES = (
    "global_server.cli.demo_cmd",
    "global_server.cli.rig_cmd",
    "global_server.cli.triangulate_cmd",
    "global_server.cli.sim_cmd",
    "global_server.cli.cameras_cmd",
    "global_server.cli.trigger_cmd",
    "global_server.cli.calibrate_cmd",
)

EXIT_USER_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="oms",
        description="OpenMonkeyStudio appliance: markerless 3D motion capture of macaques.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except (CommandError, ValueError, OSError) as exc:
        print(f"oms {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"oms {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
