"""The ``oms`` command line: one subcommand module per part of the appliance.

Each module in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its
subcommand and sets ``func`` on the parser; ``func(args)`` returns the exit status.
Operator errors (``CommandError``, the known operator errors of the layers: see
:mod:`global_server.cli.errors`) are one line on stderr and exit status 2; anything else
is a bug: exit status 1, a one-line summary, and the traceback with ``-v`` (before or
after the subcommand) or ``OMS_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import logging
import os
import sys
import traceback
from collections.abc import Iterator, Sequence

from global_server.cli.errors import (
    EXIT_INTERNAL_ERROR,
    EXIT_OPERATOR_ERROR,
    CommandError,
    is_operator_error,
    one_line,
)

COMMAND_MODULES = (
    "global_server.cli.demo_cmd",
    "global_server.cli.rig_cmd",
    "global_server.cli.triangulate_cmd",
    "global_server.cli.sim_cmd",
    "global_server.cli.cameras_cmd",
    "global_server.cli.trigger_cmd",
    "global_server.cli.session_cmd",
    "global_server.cli.archive_cmd",
    "global_server.cli.export_cmd",
    "global_server.cli.keys_cmd",
    "global_server.cli.local_server_cmd",
    "global_server.cli.model_cmd",
    "global_server.cli.infer_cmd",
    "global_server.cli.pose_worker_cmd",
    "global_server.cli.pose_server_cmd",
    "global_server.cli.pose_cmd",
    "global_server.cli.dataset_cmd",
    "global_server.cli.global_server_cmd",
    "global_server.cli.sync_check_cmd",
    "global_server.cli.status_cmd",
    "global_server.cli.calibrate_cmd",
)

EXIT_USER_ERROR = EXIT_OPERATOR_ERROR  # the name older callers import
DISTRIBUTION = "openmonkeystudio"
DEBUG_VARIABLE = "OMS_DEBUG"
_VERBOSE_AT = "verbose_at_depth_"  # -v given after the n-th subcommand word

__all__ = ["COMMAND_MODULES", "CommandError", "build_parser", "main", "version"]


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless the help already states it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        if _shows_default(action) and "default" not in help_text:
            help_text += " (default: %(default)s)"
        return help_text


def _shows_default(action: argparse.Action) -> bool:
    if not action.option_strings or action.default in (None, False, argparse.SUPPRESS):
        return False
    return not isinstance(action, argparse._HelpAction | argparse._VersionAction | argparse._CountAction)


def version() -> str:
    """The installed distribution's version, or a note that it is not installed."""
    try:
        return importlib.metadata.version(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        return "unknown (the openmonkeystudio distribution is not installed)"


def _parsers(parser: argparse.ArgumentParser, depth: int = 0) -> Iterator[tuple[int, argparse.ArgumentParser]]:
    yield depth, parser
    seen: set[int] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                if id(sub) not in seen:  # aliases map to the same parser
                    seen.add(id(sub))
                    yield from _parsers(sub, depth + 1)


def _finish(parser: argparse.ArgumentParser) -> None:
    """Give every subcommand ``-v`` and defaults in its help, whoever registered it."""
    for depth, sub in _parsers(parser):
        sub.formatter_class = HelpFormatter
        for action in sub._actions:
            if action.help is None and _shows_default(action):
                action.help = "(default: %(default)s)"
        if depth:
            # One destination per depth: argparse copies a subcommand's namespace over its
            # parent's, so a shared one would lose `oms -v sim render -v`'s first -v.
            sub.add_argument(
                "-v", "--verbose", action="count", default=0, dest=f"{_VERBOSE_AT}{depth}",
                help="more log output; with an internal error, its traceback",
            )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="oms",
        description="OpenMonkeyStudio appliance: markerless 3D motion capture of macaques.",
        epilog=f"Exit status: 0 done, 2 operator error (bad arguments, files or settings), "
        f"1 internal error (a bug: rerun with -v or {DEBUG_VARIABLE}=1 for the traceback).",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0,
        help="more log output; with an internal error, its traceback",
    )
    parser.add_argument("--version", action="version", version=f"oms {version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    _finish(parser)
    return parser


def _verbosity(args: argparse.Namespace) -> int:
    return args.verbose + sum(v for k, v in vars(args).items() if k.startswith(_VERBOSE_AT))


def _debugging() -> bool:
    return os.environ.get(DEBUG_VARIABLE, "").strip() not in ("", "0")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    verbosity = _verbosity(args)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(verbosity, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"oms {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if is_operator_error(exc, args):
            if _debugging():
                traceback.print_exception(exc, file=sys.stderr)
            print(f"oms {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
            return EXIT_OPERATOR_ERROR
        if verbosity or _debugging():
            traceback.print_exception(exc, file=sys.stderr)
            hint = "the traceback is above"
        else:
            hint = f"rerun with -v or {DEBUG_VARIABLE}=1 for the traceback"
        summary = one_line(str(exc)) or "(no message)"
        print(
            f"oms {args.command}: internal error (a bug, please report it): "
            f"{type(exc).__name__}: {summary} [{hint}]",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
