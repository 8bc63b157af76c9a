"""ControlServer / ControlClient over real ZeroMQ sockets on loopback."""

from __future__ import annotations

import threading
import time

import msgpack
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from global_server.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Arm,
    Configure,
    Error,
    ErrorCode,
    Register,
    Shutdown,
    Start,
    Status,
    decode_envelope,
    encode,
)
from global_server.protocol.control import (
    CommandFailed,
    ControlClient,
    ControlServer,
    ControlTimeout,
    Peer,
    PeerEvent,
    RemoteError,
)

FAST_HEARTBEAT_S = 0.05


def _status(message: Status, peer: Peer) -> Ack:
    return Ack(state="idle")


def _arm(message: Arm, peer: Peer) -> Ack:
    raise CommandFailed(ErrorCode.ILLEGAL_STATE, "cannot arm in state 'idle' (configure first)")


def _start(message: Start, peer: Peer) -> Ack:
    raise ZeroDivisionError("a handler bug")


HANDLERS = {Status: _status, Arm: _arm, Start: _start}



@pytest.fixture(autouse=True)
def no_threads_left():
    """Every endpoint a test opens is closed again: no I/O, handler or beacon thread stays."""
    yield
    left = [t.name for t in threading.enumerate() if t.name.startswith(("control-server", "control-client"))]
    assert left == []

@pytest.fixture
def server():
    with ControlServer("tcp://127.0.0.1:0", HANDLERS, heartbeat_interval_s=FAST_HEARTBEAT_S) as s:
        yield s


@pytest.fixture
def client(server: ControlServer):
    with ControlClient(server.endpoint, heartbeat_interval_s=FAST_HEARTBEAT_S) as c:
        assert c.wait_for_server(5.0)
        yield c


@pytest.fixture
def raw(server: ControlServer):
    """A bare DEALER that sends whatever bytes a test likes."""
    context = zmq.Context()
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.endpoint)
    yield sock
    sock.close(0)
    context.term()


def _replies(sock: zmq.Socket, timeout_ms: int = 5000):
    while sock.poll(timeout_ms):
        yield decode_envelope(sock.recv())


def test_a_request_gets_its_reply(client: ControlClient) -> None:
    assert client.request(Status()) == Ack(state="idle")


def test_a_refusal_comes_back_as_a_remote_error_with_its_code(client: ControlClient) -> None:
    with pytest.raises(RemoteError, match=r"^illegal_state: cannot arm in state 'idle' \(configure first\)$") as caught:
        client.request(Arm("s1"))
    assert caught.value.code == "illegal_state"


def test_a_crashing_handler_is_an_internal_error_and_the_server_stays_up(
    server: ControlServer, client: ControlClient, caplog: pytest.LogCaptureFixture
) -> None:
    with pytest.raises(RemoteError, match=r"^internal: the handler for 'start' failed: ZeroDivisionError\('a handler bug'\)$"):
        client.request(Start("s1"))
    assert client.request(Status()) == Ack(state="idle")
    assert server.stats().handler_failures == 1
    assert "the handler for 'start' failed" in caplog.text


def test_a_message_without_a_handler_is_unsupported(client: ControlClient) -> None:
    with pytest.raises(RemoteError, match=r"^unsupported: control-server does not handle 'shutdown' messages$"):
        client.request(Shutdown())


def test_the_server_sends_commands_to_a_connected_client(server: ControlServer) -> None:
    received: list[Configure] = []

    def on_configure(message: Configure, peer: Peer) -> Ack:
        received.append(message)
        return Ack(state="configured", detail=message.session)

    with ControlClient(server.endpoint, {Configure: on_configure}, heartbeat_interval_s=FAST_HEARTBEAT_S) as c:
        assert c.wait_for_server(5.0)
        (peer,) = [p.peer for p in server.peers() if p.alive]
        reply = server.request(peer, Configure("s1", "rig", "cal"), timeout_s=5.0)
    assert reply == Ack(state="configured", detail="s1")
    assert received == [Configure("s1", "rig", "cal")]


def test_garbage_gets_an_error_reply_naming_it(raw: zmq.Socket) -> None:
    raw.send(b"\xc1")
    reply = next(_replies(raw))
    assert reply.message == Error("malformed", "not a msgpack message: FormatError")


def test_a_mistyped_request_is_answered_with_its_id(raw: zmq.Socket) -> None:
    raw.send(msgpack.packb({"protocol": PROTOCOL_VERSION, "type": "arm", "session": 7, "id": 99}))
    reply = next(_replies(raw))
    assert reply.reply_to == 99
    assert reply.message == Error("invalid_field", "arm.session must be a string, got the number 7")


def test_a_register_of_another_major_version_is_refused_naming_both(raw: zmq.Socket) -> None:
    raw.send(msgpack.packb({"protocol": "9.1", "type": "register", "host": "h", "id": 1}))
    reply = next(_replies(raw))
    assert reply.message == Error(
        "version_mismatch", f"protocol version 9.1 is not compatible with this side's {PROTOCOL_VERSION}"
    )


def test_a_multipart_message_is_malformed(raw: zmq.Socket) -> None:
    raw.send_multipart([encode(Status(), id=1), b"extra"])
    assert next(_replies(raw)).message == Error("malformed", "a message is one frame, got 2")


def test_an_oversize_message_gets_an_error_and_the_server_stays_up() -> None:
    with (
        ControlServer("tcp://127.0.0.1:0", HANDLERS, max_message_bytes=1000) as server,
        ControlClient(server.endpoint) as client,
    ):
        client.send_raw(encode(Register("h", "0.1", ("c" * 1500,), 1), id=5))
        client.request(Status(), timeout_s=5.0)
        assert server.stats().errors_sent == {"oversize": 1}


def test_peers_join_and_are_lost_when_their_heartbeats_stop(server: ControlServer) -> None:
    events: list[PeerEvent] = []
    lost = threading.Event()

    def on_event(event: PeerEvent) -> None:
        events.append(event)
        if event.kind == "lost":
            lost.set()

    with server.subscribe_peers(on_event):
        with ControlClient(server.endpoint, heartbeat_interval_s=FAST_HEARTBEAT_S) as c:
            assert c.wait_for_server(5.0)
        assert lost.wait(5.0)
    assert [e.kind for e in events] == ["joined", "lost"]
    assert [p.alive for p in server.peers()] == [False]


def test_a_client_sees_the_server_go_and_times_out() -> None:
    server = ControlServer("tcp://127.0.0.1:0", HANDLERS, heartbeat_interval_s=FAST_HEARTBEAT_S)
    with ControlClient(server.endpoint, heartbeat_interval_s=FAST_HEARTBEAT_S) as client:
        assert client.wait_for_server(5.0)
        server.close()
        with pytest.raises(ControlTimeout, match=r"^control-client: no reply to 'status' within 0\.2 s$"):
            client.request(Status(), timeout_s=0.2)
        assert not client.server_alive


def test_a_server_restarted_within_the_timeout_is_a_new_connection_to_the_client() -> None:
    """Never silent long enough to be missed: the client counts the new handshake instead."""
    server = ControlServer("tcp://127.0.0.1:0", HANDLERS)
    endpoint = server.endpoint
    with ControlClient(endpoint) as client:
        assert client.wait_for_server(5.0)
        client.request(Status(), timeout_s=5.0)
        assert _eventually(lambda: client.connections == 1)
        server.close()
        with ControlServer(endpoint, HANDLERS) as again:  # at once: well inside 1.5 s
            client.request(Status(), timeout_s=5.0)  # reconnected (ZeroMQ does it by itself)
            # the monitor's event and the reply travel apart: the count follows within moments
            assert _eventually(lambda: client.connections == 2)
            assert client.server_alive and len(again.peers()) == 1


def _eventually(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_bad_handlers_are_refused_when_the_endpoint_is_made() -> None:
    with pytest.raises(TypeError, match=r"^control-server: handlers are keyed by message class"):
        ControlServer("tcp://127.0.0.1:0", {"status": _status})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match=r"^control-client: heartbeat_interval_s must be > 0, got 0$"):
        ControlClient("tcp://127.0.0.1:1", heartbeat_interval_s=0)


# -- fuzz over the real socket: the server answers and stays up -------------------------------

valid = encode(Register("local1", "0.1", ("cam_1", "cam_2"), 1234), id=3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.one_of(
        st.binary(max_size=300),
        st.tuples(st.integers(0, len(valid) - 1), st.integers(0, 255)).map(
            lambda edit: valid[: edit[0]] + bytes([edit[1]]) + valid[edit[0] + 1 :]
        ),
        st.integers(1, len(valid) - 1).map(lambda n: valid[:n]),
    )
)
def test_fuzzed_messages_over_the_socket_never_take_the_server_down(raw: zmq.Socket, data: bytes) -> None:
    raw.send(data)
    raw.send(encode(Status(), id=2**40))
    for reply in _replies(raw):  # every reply decodes; the status reply shows the server is up
        if reply.reply_to == 2**40:
            assert reply.message == Ack(state="idle")
            break
        assert isinstance(reply.message, Error)
    else:
        pytest.fail("the server stopped answering")


# -- many sends at once: nothing lost, nothing raised (issue 12) ------------------------------


def test_thousands_of_queued_sends_all_arrive_in_order_then_a_request_is_answered() -> None:
    from global_server.protocol import Preflight

    seen: list[str] = []
    with (
        ControlServer("tcp://127.0.0.1:0", {**HANDLERS, Preflight: lambda m, p: seen.append(m.session)}) as server,
        ControlClient(server.endpoint, heartbeat_interval_s=FAST_HEARTBEAT_S) as client,
    ):
        assert client.wait_for_server(5.0)
        count = 20_000  # far over the sockets' high-water marks (1000) and the old wake-up pipe's
        for i in range(count):
            client.send(Preflight(f"s{i}"))
        assert client.request(Status(), timeout_s=60) == Ack(state="idle")  # handled after all of them
        assert seen == [f"s{i}" for i in range(count)]
        stats = server.stats()
        assert stats.errors_sent == {} and stats.received >= count + 1


def test_sends_to_an_absent_server_wait_in_the_outbox_then_block_and_time_out_naming_the_count(tmp_path) -> None:
    from global_server.protocol.control import OUTBOX_LIMIT

    with ControlClient(f"ipc://{tmp_path}/nobody", heartbeat_interval_s=FAST_HEARTBEAT_S) as client:
        client.send_timeout_s = 0.2
        data = encode(Status())
        sent = 0
        with pytest.raises(ControlTimeout, match=rf"^control-client: {OUTBOX_LIMIT} messages still waiting to go out after 0.2 s: the peer is not taking them$"):
            while sent < 3 * OUTBOX_LIMIT:  # ZeroMQ takes its high-water mark's worth, the outbox the rest
                client.send_raw(data)
                sent += 1
        assert sent >= OUTBOX_LIMIT  # every one before the limit was kept, none refused


def test_messages_queued_before_the_server_binds_are_delivered_when_it_comes(tmp_path) -> None:
    from global_server.protocol import Preflight

    endpoint = f"ipc://{tmp_path}/late"
    seen: list[str] = []
    with ControlClient(endpoint, heartbeat_interval_s=FAST_HEARTBEAT_S) as client:
        for i in range(3000):  # over the DEALER's high-water mark: the rest wait in the outbox
            client.send(Preflight(f"s{i}"))
        with ControlServer(endpoint, {**HANDLERS, Preflight: lambda m, p: seen.append(m.session)}) as server:
            assert client.request(Status(), timeout_s=30) == Ack(state="idle")
            assert seen == [f"s{i}" for i in range(3000)]
            assert server.stats().errors_sent == {}


def test_a_reply_queued_as_the_endpoint_closes_still_goes_out(server: ControlServer) -> None:
    asked = threading.Event()

    def shutdown(message: Shutdown, peer: Peer) -> Ack:
        asked.set()  # the owner closes the client now, while this reply is still being made
        time.sleep(0.05)
        return Ack(state="shutting_down")

    client = ControlClient(server.endpoint, {Shutdown: shutdown}, heartbeat_interval_s=FAST_HEARTBEAT_S)
    try:
        assert client.wait_for_server(5.0)
        peer = next(p.peer for p in server.peers())
        closer = threading.Thread(target=lambda: (asked.wait(5.0), client.close()))
        closer.start()
        assert server.request(peer, Shutdown(), timeout_s=5.0) == Ack(state="shutting_down")
        closer.join()
    finally:
        client.close()
