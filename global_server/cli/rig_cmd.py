"""``oms rig``: check a rig file (RIG.toml)."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("rig", help="check a rig file (RIG.toml)", description="check a rig file (RIG.toml).")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("oms rig", "foundation")
