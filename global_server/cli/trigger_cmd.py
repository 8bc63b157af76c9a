"""``oms trigger``: drive the trigger generator."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("trigger", help="drive the trigger generator", description="drive the trigger generator.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("oms trigger", "trigger generators")
