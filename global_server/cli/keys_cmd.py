"""``oms keys``: the CURVE keys of the control plane (global_server/protocol/curve.py).

``oms keys init DIR`` makes the server and client key pairs and the allow-list of client
keys, refusing to overwrite existing keys.
"""

from __future__ import annotations

import argparse
import pathlib

from global_server.cli.errors import CommandError
from global_server.protocol.curve import KeyFileError, init_keys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "keys",
        help="make the CURVE keys of the control plane",
        description="make the CURVE keys that authenticate and encrypt the control plane.",
    )
    actions = parser.add_subparsers(dest="keys_action", metavar="ACTION")
    actions.required = True
    init = actions.add_parser(
        "init",
        help="make server and client key pairs and the allow-list",
        description="Write DIR/server.key(_secret), DIR/client.key(_secret) and "
        "DIR/allowed_clients/client.key (secret files mode 0600). Copy server.key_secret "
        "and allowed_clients/ to the global server, client.key_secret and server.key to "
        "every local server and operator machine.",
    )
    init.add_argument("folder", type=pathlib.Path, metavar="DIR", help="key folder (made if absent)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        written = init_keys(args.folder)
    except KeyFileError as exc:
        raise CommandError(str(exc)) from exc
    for path in written:
        print(path)
    return 0
