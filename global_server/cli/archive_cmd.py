"""``oms archive DIR --to DEST``: copy a session with verification; resumable.

Copies into ``DEST/<session folder name>``, re-reads every checksum at the destination,
then marks the records archived (which frees ring space in record mode). Rerun after an
interruption: it goes on where it stopped. It may run while the session records.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from tqdm import tqdm

from acquisition.storage.archive import archive_session
from acquisition.storage.format import StorageFormatError
from acquisition.storage.ring_files import VolumeFull
from global_server.cli.errors import CommandError


def run(args: argparse.Namespace) -> int:
    bar = tqdm(unit="record", file=sys.stderr, disable=args.quiet or not sys.stderr.isatty(), desc="archive")
    try:
        dest, results = archive_session(pathlib.Path(args.dir), pathlib.Path(args.to), progress=bar.update)
    except (StorageFormatError, VolumeFull) as exc:
        raise CommandError(str(exc)) from None
    finally:
        bar.close()
    for r in results:
        print(f"{r.camera}: {r.copied_frames} frames and {r.copied_gaps} gaps copied, {r.already} already archived"
              + (f", {r.lost_to_ring} lost to ring overwrite" if r.lost_to_ring else "")
              + (f", {r.corrupt_at_source} corrupt at the source (not copied)" if r.corrupt_at_source else ""))
    print(f"archived to {dest}")
    return 1 if any(r.corrupt_at_source for r in results) else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("archive", help="copy a session with verification (resumable)",
                                   description="copy a session folder to another volume, verify it there, and mark "
                                               "what is archived; exit 1 when source records were corrupt.")
    parser.add_argument("dir", metavar="DIR", help="the session folder")
    parser.add_argument("--to", required=True, metavar="DEST", help="folder that receives DEST/<session name>")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
