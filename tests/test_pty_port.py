"""The pseudo-terminal serving helper: real serial I/O through pyserial, and its faults."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator

import pytest
import serial

from trigger.emulators.pty_port import LineAssembler, LineSettings, PtyPort, PtyServer


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


class Recorder:
    """An echo handler that remembers what it was fed."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.assembler = LineAssembler(self.answer)

    def answer(self, line: str) -> str | None:
        self.lines.append(line)
        return line.upper() if line.endswith("?") else None

    def feed(self, data: bytes) -> bytes:
        return self.assembler.feed(data)


@pytest.fixture(autouse=True)
def no_threads_left_behind() -> Iterator[None]:
    before = set(threading.enumerate())
    yield
    assert set(threading.enumerate()) <= before


@pytest.fixture
def recorder() -> Recorder:
    return Recorder()


@pytest.fixture
def server(recorder: Recorder) -> Iterator[PtyServer]:
    with PtyServer(recorder) as served:
        yield served


@pytest.fixture
def client(server: PtyServer) -> Iterator[serial.Serial]:
    with serial.Serial(server.port, 9600, stopbits=2, timeout=0.2) as port:
        yield port


def test_line_assembler_splits_lines_across_chunks_and_drops_cr() -> None:
    seen: list[str] = []
    assembler = LineAssembler(lambda line: seen.append(line) or f"<{line}>")
    assert assembler.feed(b"ab") == b""
    assert assembler.feed(b"c\r\nd\n\ne") == b"<abc>\r\n<d>\r\n<>\r\n"
    assert seen == ["abc", "d", ""]


@pytest.mark.system
def test_round_trip_through_pyserial(client: serial.Serial, recorder: Recorder) -> None:
    client.write(b"hello?\nquiet\n")
    assert client.readline() == b"HELLO?\r\n"
    assert client.readline() == b""
    assert recorder.lines == ["hello?", "quiet"]


@pytest.mark.system
def test_line_settings_are_what_the_client_set(server: PtyServer) -> None:
    with serial.Serial(server.port, 4800, stopbits=2, timeout=0.1):
        assert server.line_settings() == LineSettings(baud=4800, bytesize=8, parity="N", stopbits=2)
    with serial.Serial(server.port, 9600, timeout=0.1):
        assert server.line_settings() == LineSettings(baud=9600, bytesize=8, parity="N", stopbits=1)


@pytest.mark.system
def test_silent_server_still_executes_but_never_replies(
    server: PtyServer, client: serial.Serial, recorder: Recorder
) -> None:
    server.go_silent()
    client.write(b"one?\n")
    assert client.readline() == b""
    assert recorder.lines == ["one?"]
    server.go_silent(False)
    client.write(b"two?\n")
    assert client.readline() == b"TWO?\r\n"


@pytest.mark.system
def test_hung_server_discards_input_unheard(
    server: PtyServer, client: serial.Serial, recorder: Recorder
) -> None:
    server.go_silent(still_executes=False)
    client.write(b"lost?\n")
    assert client.readline() == b""
    assert recorder.lines == []


@pytest.mark.system
def test_send_writes_unsolicited_bytes(server: PtyServer, client: serial.Serial) -> None:
    server.send(b"COUNT 7\n")
    assert client.readline() == b"COUNT 7\n"


@pytest.mark.system
def test_dropped_connection_fails_the_clients_next_io(
    server: PtyServer, client: serial.Serial
) -> None:
    server.drop_connection()
    assert not server.connected
    with pytest.raises(serial.SerialException):
        client.write(b"anyone?\n")
        client.readline()


@pytest.mark.system
def test_pty_port_read_times_out_empty_and_close_releases_fds() -> None:
    before = open_fds()
    port = PtyPort()
    assert port.read(timeout_s=0.01) == b""
    with serial.Serial(port.port, 9600, timeout=0.2) as client:
        port.write(b"x\n")
        assert client.readline() == b"x\n"
        client.write(b"y")
        assert port.read(timeout_s=0.5) == b"y"
    port.close()
    port.close()
    assert open_fds() == before
    with pytest.raises(OSError, match=r"^\[Errno 9\] pseudo-terminal /dev/pts/\d+ is closed$"):
        port.read()


@pytest.mark.system
def test_server_close_is_idempotent_and_leaves_no_fds(recorder: Recorder) -> None:
    before = open_fds()
    server = PtyServer(recorder)
    server.drop_connection()
    server.close()
    server.close()
    assert open_fds() == before
    assert server.error is None
