"""``oms session``: the verbs that act on one recording session.

    oms session verify DIR     re-read every record and checksum; exit 1 when anything is corrupt

The group is shared: the global server's ``start``/``stop``/``report`` join it. To add
a verb, write ``_register_NAME(verbs)`` (it adds a parser and sets ``func``) and list it
in ``VERBS``.
"""

from __future__ import annotations

import argparse
import pathlib

from acquisition.storage.format import StorageFormatError
from acquisition.storage.verify import verify_session
from global_server.cli.errors import CommandError

EXIT_CORRUPT = 1


def _verify(args: argparse.Namespace) -> int:
    try:
        verdicts = verify_session(pathlib.Path(args.dir))
    except StorageFormatError as exc:
        raise CommandError(str(exc)) from None
    for verdict in verdicts:
        print(verdict.line())
    corrupt = [v.camera for v in verdicts if v.corrupt]
    print(f"{len(verdicts)} cameras, {len(corrupt)} with corrupt or torn records" + (f": {', '.join(corrupt)}" if corrupt else ""))
    return EXIT_CORRUPT if corrupt else 0


def _register_verify(verbs: argparse._SubParsersAction) -> None:
    verify = verbs.add_parser("verify", help="re-read every record and checksum of a session folder",
                              description="re-read every record and checksum; print per camera frames, gaps by "
                                          "kind, torn and corrupt records; exit status 1 when anything is corrupt.")
    verify.add_argument("dir", metavar="DIR", help="the session folder")
    verify.set_defaults(func=_verify)


VERBS = (_register_verify,)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("session", help="act on a recording session", description="act on a recording session.")
    verbs = parser.add_subparsers(dest="session_command", metavar="VERB")
    verbs.required = True
    for add in VERBS:
        add(verbs)
