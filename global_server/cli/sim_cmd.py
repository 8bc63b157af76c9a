"""``oms sim``: render the simulated studio."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim", help="render the simulated studio", description="render the simulated studio.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("oms sim", "simulated studio")
