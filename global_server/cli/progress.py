"""Progress bars of the long-running commands: tqdm on stderr, only where someone watches.

A bar is drawn when stderr is a terminal and the operator did not pass ``--quiet``; in a
pipe, a log file or a test it is disabled, so captured stderr keeps one line per error.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(total: int, description: str, *, unit: str, quiet: bool = False) -> tqdm:
    """A tqdm bar of ``total`` steps; use it as a context manager and ``update(n)`` it."""
    disabled = quiet or not sys.stderr.isatty()
    return tqdm(
        total=total, desc=description, unit=unit, file=sys.stderr, disable=disabled,
        dynamic_ncols=True, leave=False,
    )


def add_quiet_option(parser) -> None:
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
