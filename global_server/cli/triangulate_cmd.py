"""``oms triangulate``: triangulate 2D detections into 3D landmarks."""

from __future__ import annotations

import argparse

from global_server.cli.errors import NotYetAvailable


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("triangulate", help="triangulate 2D detections into 3D landmarks", description="triangulate 2D detections into 3D landmarks.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotYetAvailable("oms triangulate", "foundation")
