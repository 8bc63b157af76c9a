"""CURVE on the control plane: keys from 'oms keys init', and peers without an allowed key."""

from __future__ import annotations

import os
import pathlib
import stat
import threading

import pytest
import zmq

from global_server.cli import main
from global_server.protocol import Ack, Status
from global_server.protocol.control import ControlClient, ControlServer, ControlTimeout, Peer
from global_server.protocol.curve import (
    CurveClientKeys,
    KeyFileError,
    init_keys,
    load_client_keys,
    load_server_keys,
)

REFUSED_TIMEOUT_S = 0.5



@pytest.fixture(autouse=True)
def no_threads_left():
    """Every endpoint a test opens is closed again: no I/O, handler or beacon thread stays."""
    yield
    left = [t.name for t in threading.enumerate() if t.name.startswith(("control-server", "control-client", "Thread"))]
    assert left == []

def test_this_libzmq_has_curve() -> None:
    assert zmq.has("curve")


def test_oms_keys_init_writes_both_pairs_and_the_allow_list(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "keys"
    assert main(["keys", "init", str(folder)]) == 0
    names = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    assert names == ["allowed_clients/client.key", "client.key", "client.key_secret", "server.key", "server.key_secret"]
    for secret in ("server.key_secret", "client.key_secret"):
        assert stat.S_IMODE((folder / secret).stat().st_mode) == 0o600
    assert len(capsys.readouterr().out.splitlines()) == 5
    assert load_client_keys(folder).server_public == load_server_keys(folder).public


def test_init_refuses_to_overwrite_keys(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    init_keys(tmp_path)
    assert main(["keys", "init", str(tmp_path)]) == 2
    assert f"{tmp_path}: already holds keys" in capsys.readouterr().err


def test_a_secret_readable_by_others_is_refused(tmp_path: pathlib.Path) -> None:
    init_keys(tmp_path)
    os.chmod(tmp_path / "client.key_secret", 0o644)
    with pytest.raises(KeyFileError, match=r"client\.key_secret: secret key file is readable by others \(mode 0644\); run 'chmod 600 "):
        load_client_keys(tmp_path)


def test_missing_and_broken_key_files_are_named(tmp_path: pathlib.Path) -> None:
    with pytest.raises(KeyFileError, match=r"server\.key_secret: no such key file \(make keys with 'oms keys init DIR'\)$"):
        load_server_keys(tmp_path)
    init_keys(tmp_path)
    (tmp_path / "server.key").write_text("not a certificate\n")
    with pytest.raises(KeyFileError, match=r"server\.key: not a ZeroMQ CURVE public key file$"):
        load_client_keys(tmp_path)
    for key in (tmp_path / "allowed_clients").iterdir():
        key.unlink()
    with pytest.raises(KeyFileError, match=r"allowed_clients: no allowed client keys \(\*\.key\); no client could connect$"):
        load_server_keys(tmp_path)


@pytest.fixture
def keys(tmp_path: pathlib.Path) -> pathlib.Path:
    init_keys(tmp_path)
    return tmp_path


@pytest.fixture
def guarded(keys: pathlib.Path):
    """A CURVE server whose handler records every peer it ever served."""
    served: list[Peer] = []
    lock = threading.Lock()

    def on_status(message: Status, peer: Peer) -> Ack:
        with lock:
            served.append(peer)
        return Ack(state="idle")

    with ControlServer("tcp://127.0.0.1:0", {Status: on_status}, keys=load_server_keys(keys)) as server:
        yield server, served


def test_a_client_with_the_allowed_key_is_served_and_known_by_its_key(keys: pathlib.Path, guarded) -> None:
    server, served = guarded
    client_keys = load_client_keys(keys)
    with ControlClient(server.endpoint, keys=client_keys) as client:
        assert client.request(Status()) == Ack(state="idle")
    assert [p.public_key for p in served] == [client_keys.public.decode()]


def test_an_unauthenticated_client_cannot_reach_a_handler(guarded) -> None:
    server, served = guarded
    with ControlClient(server.endpoint) as client, pytest.raises(ControlTimeout):
        client.request(Status(), timeout_s=REFUSED_TIMEOUT_S)
    assert served == [] and server.stats().received == 0


def test_a_client_with_a_key_not_on_the_list_cannot_reach_a_handler(keys: pathlib.Path, guarded) -> None:
    server, served = guarded
    public, secret = zmq.curve_keypair()
    stranger = CurveClientKeys(public, secret, load_server_keys(keys).public)
    with ControlClient(server.endpoint, keys=stranger) as client, pytest.raises(ControlTimeout):
        client.request(Status(), timeout_s=REFUSED_TIMEOUT_S)
    assert served == [] and server.stats().received == 0


def test_an_allowed_client_talking_to_an_impostor_server_gets_nowhere(keys: pathlib.Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    other = tmp_path_factory.mktemp("other-keys")
    init_keys(other)
    # the impostor admits our client key, but it cannot prove to be the server we know
    (other / "allowed_clients" / "ours.key").write_bytes((keys / "client.key").read_bytes())
    with (
        ControlServer("tcp://127.0.0.1:0", {Status: lambda m, p: Ack("idle")}, keys=load_server_keys(other)) as impostor,
        ControlClient(impostor.endpoint, keys=load_client_keys(keys)) as client,
        pytest.raises(ControlTimeout),
    ):
        client.request(Status(), timeout_s=REFUSED_TIMEOUT_S)
