"""``oms cameras``: list and check cameras."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("cameras", help="list and check cameras", description="list and check cameras.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("oms cameras", "GenICam driver layer")
