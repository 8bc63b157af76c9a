"""CURVE keys of the control plane: made by ``oms keys init DIR``, loaded by both ends.

A key folder holds, in ZeroMQ's certificate format (``zmq.auth``):

- ``server.key`` / ``server.key_secret``: the global server's pair (the secret file
  only on the server);
- ``client.key`` / ``client.key_secret``: the pair local servers and operator commands
  present;
- ``allowed_clients/``: the public key of every client the server admits (one
  ``*.key`` file each; ``client.key`` is copied there at ``init``).

Secret files are mode 0600 and refused when group or others may read them, as ssh does.
The server's ZAP authenticator reads ``allowed_clients/`` when it starts.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import stat
import tempfile
from dataclasses import dataclass

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

SERVER = "server"
CLIENT = "client"
ALLOWED_CLIENTS = "allowed_clients"
PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"


class KeyFileError(ValueError):
    """A key folder or file that cannot be used; the message names the file (a ValueError,
    so the CLI reports it in one line)."""


@dataclass(frozen=True)
class CurveServerKeys:
    public: bytes  # Z85, 40 bytes
    secret: bytes
    allowed_clients: pathlib.Path  # folder of admitted client public keys


@dataclass(frozen=True)
class CurveClientKeys:
    public: bytes
    secret: bytes
    server_public: bytes  # who we expect to talk to


def require_curve() -> None:
    if not zmq.has("curve"):
        raise KeyFileError(
            f"this libzmq ({zmq.zmq_version()}) was built without CURVE: the control plane "
            "cannot be encrypted; install a libzmq with libsodium (pyzmq's wheels have it)"
        )


def init_keys(folder: str | os.PathLike[str]) -> list[pathlib.Path]:
    """Make the server and client pairs and the allow-list in ``folder``; the paths written.

    Refuses to overwrite: replacing keys locks every host out until they get the new ones.
    """
    require_curve()
    folder = pathlib.Path(folder)
    targets = [folder / f"{name}{suffix}" for name in (SERVER, CLIENT) for suffix in (PUBLIC_SUFFIX, SECRET_SUFFIX)]
    targets.append(folder / ALLOWED_CLIENTS / f"{CLIENT}{PUBLIC_SUFFIX}")
    existing = [str(p) for p in targets if p.exists()]
    if existing:
        raise KeyFileError(f"{folder}: already holds keys ({', '.join(existing)}); refusing to overwrite")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / ALLOWED_CLIENTS).mkdir(exist_ok=True)
    # Written in a private (0700) scratch folder and chmod-ed there, so a secret is never
    # readable by others even for a moment, then moved into place.
    with tempfile.TemporaryDirectory(dir=folder, prefix=".keys-") as scratch:
        for name in (SERVER, CLIENT):
            public, secret = zmq.auth.create_certificates(scratch, name)
            os.chmod(secret, 0o600)
            os.chmod(public, 0o644)
        shutil.copy2(pathlib.Path(scratch) / f"{CLIENT}{PUBLIC_SUFFIX}", targets[4])
        for target in targets[:4]:
            os.replace(pathlib.Path(scratch) / target.name, target)
    return targets


def _check_private(path: pathlib.Path) -> None:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise KeyFileError(
            f"{path}: secret key file is readable by others (mode {mode:04o}); run 'chmod 600 {path}'"
        )


def _load(path: pathlib.Path, *, secret: bool) -> tuple[bytes, bytes | None]:
    if not path.is_file():
        raise KeyFileError(f"{path}: no such key file (make keys with 'oms keys init DIR')")
    if secret:
        _check_private(path)
    kind = "secret" if secret else "public"
    try:
        public, secret_key = zmq.auth.load_certificate(path)
    except (ValueError, OSError, UnicodeDecodeError):
        public = secret_key = None
    if public is None or len(public) != 40 or (secret and (secret_key is None or len(secret_key) != 40)):
        raise KeyFileError(f"{path}: not a ZeroMQ CURVE {kind} key file")
    return public, secret_key


def load_server_keys(folder: str | os.PathLike[str]) -> CurveServerKeys:
    require_curve()
    folder = pathlib.Path(folder)
    public, secret = _load(folder / f"{SERVER}{SECRET_SUFFIX}", secret=True)
    allowed = folder / ALLOWED_CLIENTS
    if not allowed.is_dir() or not any(allowed.glob(f"*{PUBLIC_SUFFIX}")):
        raise KeyFileError(f"{allowed}: no allowed client keys (*.key); no client could connect")
    assert secret is not None
    return CurveServerKeys(public, secret, allowed)


def load_client_keys(folder: str | os.PathLike[str], name: str = CLIENT) -> CurveClientKeys:
    require_curve()
    folder = pathlib.Path(folder)
    public, secret = _load(folder / f"{name}{SECRET_SUFFIX}", secret=True)
    server_public, _ = _load(folder / f"{SERVER}{PUBLIC_SUFFIX}", secret=False)
    assert secret is not None
    return CurveClientKeys(public, secret, server_public)


def start_authenticator(context: zmq.Context, keys: CurveServerKeys) -> ThreadAuthenticator:
    """A ZAP handler on ``context`` admitting CURVE clients whose key is in the allow-list."""
    authenticator = ThreadAuthenticator(context)
    authenticator.start()
    authenticator.configure_curve(domain="*", location=str(keys.allowed_clients))
    return authenticator
