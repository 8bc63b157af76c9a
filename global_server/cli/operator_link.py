"""What every operator command shares: the rig, the keys, and a request to the global server.

Keys (``--keys DIR``): the option, else ``$OMS_KEYS``, else a ``keys/`` folder beside the
rig file; without any the control plane is unauthenticated (a lab's test bench). A
client whose key the server does not allow never completes the CURVE handshake: it sees
no answer at all, so the command says that nothing was done and why that may be.
"""

from __future__ import annotations

import argparse
import os
import pathlib

from acquisition.rig_model import RigFile
from acquisition.rigfile import load_rig_file
from global_server.cli.errors import CommandError
from global_server.protocol import messages as m
from global_server.protocol.control import ControlClient, ControlTimeout, RemoteError
from global_server.protocol.curve import (
    CurveClientKeys,
    CurveServerKeys,
    KeyFileError,
    load_client_keys,
    load_server_keys,
)

KEYS_VARIABLE = "OMS_KEYS"
KEYS_FOLDER = "keys"  # beside the rig file
TIMEOUT_VARIABLE = (
    "OMS_CONTROL_TIMEOUT_S"  # how long a command waits for the global server's answer
)
DEFAULT_TIMEOUT_S = 10.0


def add_rig_and_keys(parser: argparse.ArgumentParser, *, rig_required: bool = True) -> None:
    parser.add_argument("--rig", required=rig_required, metavar="RIG.toml", help="the rig file")
    parser.add_argument(
        "--keys", metavar="DIR", default=None,
        help=f"the CURVE key folder from 'oms keys init' (default: ${KEYS_VARIABLE}, else {KEYS_FOLDER}/ beside the rig "
        "file where it exists, else no authentication)",
    )  # fmt: skip


def load_rig(args: argparse.Namespace) -> RigFile:
    return load_rig_file(args.rig)


def keys_folder(args: argparse.Namespace, rig: RigFile | None) -> pathlib.Path | None:
    if args.keys:
        return pathlib.Path(args.keys)
    if os.environ.get(KEYS_VARIABLE):
        return pathlib.Path(os.environ[KEYS_VARIABLE])
    if rig is not None and (rig.path.parent / KEYS_FOLDER).is_dir():
        return rig.path.parent / KEYS_FOLDER
    return None


def client_keys(args: argparse.Namespace, rig: RigFile | None) -> CurveClientKeys | None:
    folder = keys_folder(args, rig)
    if folder is None:
        return None
    try:
        return load_client_keys(folder)
    except KeyFileError as exc:
        raise CommandError(str(exc)) from None


def server_keys(args: argparse.Namespace, rig: RigFile | None) -> CurveServerKeys | None:
    folder = keys_folder(args, rig)
    if folder is None:
        return None
    try:
        return load_server_keys(folder)
    except KeyFileError as exc:
        raise CommandError(str(exc)) from None


class GlobalServerLink:
    """One operator command's connection to the global server."""

    def __init__(
        self, args: argparse.Namespace, rig: RigFile, timeout_s: float | None = None
    ) -> None:
        self.endpoint = rig.endpoints.control
        self.keys = client_keys(args, rig)
        if timeout_s is None:
            text = os.environ.get(TIMEOUT_VARIABLE, str(DEFAULT_TIMEOUT_S))
            try:
                timeout_s = float(text)
            except ValueError:
                raise CommandError(
                    f"${TIMEOUT_VARIABLE} must be a number of seconds, got {text!r}"
                ) from None
            if not timeout_s > 0:
                raise CommandError(f"${TIMEOUT_VARIABLE} must be > 0 seconds, got {text!r}")
        self.timeout_s = timeout_s
        self.client = ControlClient(self.endpoint, keys=self.keys, name="oms-operator")

    def request(self, message: m.Message, timeout_s: float | None = None) -> m.Message:
        timeout_s = timeout_s or self.timeout_s
        try:
            return self.client.request(message, timeout_s)
        except ControlTimeout:
            why = (
                "it is not running, or it does not allow this client's key"
                if self.keys is not None
                else "it is not running, or it requires CURVE keys (--keys DIR)"
            )
            raise CommandError(
                f"no answer from the global server at {self.endpoint} within {timeout_s:g} s: {why}; nothing was done"
            ) from None
        except RemoteError as exc:
            raise CommandError(
                f"the global server refused {message.TYPE}: {exc.remote_message}"
            ) from None

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> GlobalServerLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
