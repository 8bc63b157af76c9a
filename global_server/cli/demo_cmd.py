"""``oms demo``: the whole appliance on the built-in simulated studio."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="run the appliance end to end on the simulated studio",
        description="Run acquisition, live pose and triangulation on the simulated studio.",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("the end-to-end demo (oms demo)", "live pose and oms demo")
