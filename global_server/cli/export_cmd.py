"""``oms export DIR --format images|video --out DEST [--cameras NAMES]``.

images: DEST/NAME/NNNNNNNN.png (lossless, named by trigger index) and DEST/NAME/frames.csv;
video: DEST/NAME.mp4 through ffmpeg (one frame per trigger index, black in gaps) and
DEST/NAME.frames.csv. The tables line exports up with DeepLabCut / anipose.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from tqdm import tqdm

from acquisition.storage.export import FORMATS, ExportError, export_session, trigger_range
from acquisition.storage.format import StorageFormatError
from acquisition.storage.reader import SessionReader
from global_server.cli.errors import CommandError


def run(args: argparse.Namespace) -> int:
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()] if args.cameras else None
    try:
        with SessionReader(pathlib.Path(args.dir), cameras) as readers:
            total = len(trigger_range(list(readers.cameras.values()))) * len(readers.cameras)
        with tqdm(total=total, unit="frame", file=sys.stderr, desc="export",
                  disable=args.quiet or not sys.stderr.isatty()) as bar:
            written = export_session(pathlib.Path(args.dir), pathlib.Path(args.out), format=args.format,
                                     cameras=cameras, fps=args.fps, progress=bar.update)
    except (StorageFormatError, ExportError) as exc:
        raise CommandError(str(exc)) from None
    for name, n in written.items():
        print(f"{name}: {n} trigger indices exported")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("export", help="export a session as PNG folders or videos, with frame tables",
                                   description="export a session as per-camera PNG folders or videos (ffmpeg), "
                                               "each with a frame table (trigger index, frame ids, timestamps, gaps).")
    parser.add_argument("dir", metavar="DIR", help="the session folder")
    parser.add_argument("--format", required=True, choices=FORMATS)
    parser.add_argument("--out", required=True, metavar="DEST", help="output folder")
    parser.add_argument("--cameras", metavar="NAMES", help="comma-separated camera names (default: all)")
    parser.add_argument("--fps", type=float, default=30.0, help="video frame rate (default 30)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
