"""Serial URLs, hostile devices and flooding ports: the trigger drivers' transport edge.

``socket://`` is tested against a local TCP server (bound to port 0) that relays to the
trigger-box emulator's pseudo-terminal, or that plays a broken box frame by frame;
``loop://`` against the 33120A driver (an echo is no 33120A, and says so).
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import socket
import threading
from collections.abc import Callable, Iterator

import pytest
import serial

from global_server import cli
from trigger.agilent33120a import Agilent33120A
from trigger.emulators.triggerbox import TriggerBoxEmulator
from trigger.emulators.triggerbox_faults import garbled
from trigger.error_log import ErrorLog
from trigger.protocol import TriggerConfig, TriggerProtocolError, TriggerState, WrongInstrument
from trigger.rate_limited_log import RateLimitedLog
from trigger.transitions import Transition, TransitionTable
from trigger.triggerbox import TriggerBox
from trigger.triggerbox_messages import Identity, Timing
from trigger.triggerbox_wire import (
    PROTOCOL_VERSION,
    Frame,
    FrameSplitter,
    MessageType,
    decode_frame,
    encode_frame,
)

FAST = 0.5
GOOD_IDENTITY = Identity(
    PROTOCOL_VERSION, (1, 0, 0), 16_000_000, 239, 10_000_000, 4, "OMS-TriggerBox/hostile"
)


@contextlib.contextmanager
def tcp_server(serve: Callable[[socket.socket, threading.Event], None]) -> Iterator[str]:
    """A one-connection TCP server on 127.0.0.1:<free port>; yields its socket:// URL."""
    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(0.1)
    stop = threading.Event()

    def accept_and_serve() -> None:
        while not stop.is_set():
            try:
                connection, _ = listener.accept()
            except TimeoutError:
                continue
            with connection:
                connection.settimeout(0.05)
                serve(connection, stop)
            return

    thread = threading.Thread(target=accept_and_serve, name="test tcp server")
    thread.start()
    try:
        yield f"socket://127.0.0.1:{listener.getsockname()[1]}"
    finally:
        stop.set()
        thread.join()
        listener.close()


def relay_to(port: str) -> Callable[[socket.socket, threading.Event], None]:
    """Serve by relaying bytes both ways between the TCP client and a serial port."""

    def serve(connection: socket.socket, stop: threading.Event) -> None:
        with serial.Serial(port, timeout=0.02) as line:
            while not stop.is_set():
                try:
                    data = connection.recv(4096)
                    if not data:
                        return
                    line.write(data)
                except TimeoutError:
                    pass
                waiting = line.read(line.in_waiting or 1)
                if waiting:
                    connection.sendall(waiting)

    return serve


def scripted_box(
    reply: Callable[[Frame], tuple[MessageType, bytes] | None],
) -> Callable[[socket.socket, threading.Event], None]:
    """Serve as a box that answers each request frame with ``reply(frame)`` (None: silence)."""

    def serve(connection: socket.socket, stop: threading.Event) -> None:
        splitter = FrameSplitter()
        while not stop.is_set():
            try:
                data = connection.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return
            for encoded in splitter.feed(data):
                request = decode_frame(encoded)
                answer = reply(request)
                if answer is not None:
                    kind, payload = answer
                    connection.sendall(encode_frame(Frame(kind, request.seq, payload)))

    return serve


def ack(request: Frame, data: bytes = b"") -> tuple[MessageType, bytes]:
    return MessageType.ACK, bytes([request.type]) + data


def test_the_trigger_box_works_over_a_socket_url() -> None:
    with (
        TriggerBoxEmulator() as emulator,
        tcp_server(relay_to(emulator.port)) as url,
        TriggerBox(url, timeout_s=2.0) as box,
    ):
        assert box.identify().startswith("OMS-TriggerBox/emulator")
        box.configure(TriggerConfig(rate_hz=500.0))
        box.arm()
        box.start(pulses=5)
        assert emulator.pulses.wait_until_idle(10.0)
        assert box.status().pulses_emitted == 5


def test_the_33120a_driver_opens_a_loop_url_and_says_an_echo_is_no_33120a() -> None:
    with pytest.raises(
        TriggerProtocolError,
        match=(
            r"^loop://: reply to '\*IDN\?' does not parse: '\*IDN\?' \(expected four fields like "
            r"'HEWLETT-PACKARD,33120A,0,x\.x-x\.x-x\.x'\)$"
        ),
    ):
        Agilent33120A("loop://", timeout_s=FAST)


def test_a_box_acknowledging_a_rate_with_period_zero_is_a_clear_error() -> None:
    def reply(request: Frame) -> tuple[MessageType, bytes] | None:
        if request.type == MessageType.IDENTIFY:
            return ack(request, GOOD_IDENTITY.pack())
        if request.type == MessageType.SET_RATE:
            return ack(request, Timing(0, 0).pack())
        if request.type == MessageType.STOP:
            return ack(request, bytes(4))
        if request.type == MessageType.STATUS:
            return ack(request, bytes(32))  # an idle box: no rate yet
        return ack(request)

    refused = pytest.raises(
        TriggerProtocolError,
        match=(
            r"^trigger box on socket://127\.0\.0\.1:\d+: the reply to SET_RATE does not parse: "
            r"SET_RATE acknowledgement period_cycles is 0, expected > 0; the output was stopped$"
        ),
    )
    with tcp_server(scripted_box(reply)) as url, TriggerBox(url, timeout_s=FAST) as box, refused:
        box.configure(TriggerConfig(rate_hz=30.0))


@pytest.mark.parametrize(
    ("identity", "message"),
    [
        (
            Identity(PROTOCOL_VERSION, (1, 0, 0), 0, 239, 10_000_000, 4, "OMS-TriggerBox/x"),
            r"IDENTITY f_cpu_hz is 0, expected > 0",
        ),
        (
            Identity(PROTOCOL_VERSION, (1, 0, 0), 16_000_000, 5000, 10, 4, "OMS-TriggerBox/x"),
            r"IDENTITY rate range is 5000\.\.10 mHz, expected 0 < min_rate_millihertz <= max_rate_millihertz",
        ),
    ],
)
def test_a_box_with_an_absurd_identity_is_refused(identity: Identity, message: str) -> None:
    def reply(request: Frame) -> tuple[MessageType, bytes]:
        return ack(request, identity.pack())

    with (
        tcp_server(scripted_box(reply)) as url,
        pytest.raises(
            WrongInstrument,
            match=(
                rf"^trigger box on socket://127\.0\.0\.1:\d+: IDENTIFY reply does not parse: {message}$"
            ),
        ),
    ):
        TriggerBox(url, timeout_s=FAST, boot_timeout_s=FAST)


def test_a_flooding_port_logs_a_few_warnings_not_one_per_frame(
    caplog: pytest.LogCaptureFixture,
) -> None:
    junk = garbled(Frame(MessageType.ACK, 1, b"\x01")) * 200

    def flood(connection: socket.socket, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                with contextlib.suppress(TimeoutError):
                    connection.recv(4096)  # take the requests, answer with junk only
                with contextlib.suppress(TimeoutError):
                    connection.sendall(junk)
            except OSError:  # the driver gave up and closed the connection
                return

    with (
        caplog.at_level(logging.WARNING, logger="trigger.triggerbox_link"),
        tcp_server(flood) as url,
        pytest.raises(WrongInstrument),
    ):
        TriggerBox(url, timeout_s=0.2, boot_timeout_s=0.6, identify_retry_s=0.2)
    discarded = [r for r in caplog.records if "discarded a frame" in r.getMessage()]
    assert 1 <= len(discarded) <= 2, len(discarded)


@pytest.mark.parametrize("value", [math.inf, math.nan, -1.0, 0.0])
def test_a_serial_timeout_must_be_finite_and_positive(value: float) -> None:
    with pytest.raises(
        ValueError,
        match=rf"^trigger box timeout_s must be a finite number of seconds > 0, got {value!r}$",
    ):
        TriggerBox("loop://", timeout_s=value)
    with pytest.raises(
        ValueError,
        match=rf"^serial timeout_s must be a finite number of seconds > 0, got {value!r}$",
    ):
        Agilent33120A("loop://", timeout_s=value)


@pytest.mark.parametrize("value", ["inf", "nan", "-1"])
def test_oms_trigger_timeout_must_be_finite(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        cli.main(
            [
                "trigger",
                "identify",
                "--device",
                "triggerbox",
                "--port",
                "/dev/null",
                "--timeout",
                value,
            ]
        )
    assert exited.value.code == 2
    assert (
        f"argument --timeout: must be a finite number of seconds > 0, got '{value}'"
        in capsys.readouterr().err
    )


# -- the trigger box from the command line, one process per command ---------------------


def oms(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = cli.main(["trigger", *argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_box_status_after_start_shows_the_rate_and_start_while_running_restarts(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with TriggerBoxEmulator() as emulator:
        port = emulator.port
        assert (
            oms(capsys, "start", "--device", "triggerbox", "--port", port, "--rate", "30")[0] == 0
        )
        status, out, _ = oms(capsys, "status", "--device", "triggerbox", "--port", port)
        assert status == 0
        assert re.match(r"running: 30\.\d+ Hz, free-running, \d+ emitted", out), out
        # like the 33120A: a start while running restarts with the new settings
        status, out, err = oms(capsys, "start", "--device", "triggerbox", "--port", port,
                               "--rate", "200", "--pulses", "60")  # fmt: skip
        assert status == 0, err
        assert emulator.pulses.wait_until_idle(10.0)
        status, out, _ = oms(capsys, "status", "--device", "triggerbox", "--port", port)
        assert re.match(r"configured: 200(\.\d+)? Hz, 60 pulses requested, 60 emitted", out), out
        assert oms(capsys, "stop", "--device", "triggerbox", "--port", port)[0] == 0


def test_box_identify_honours_timeout(capsys: pytest.CaptureFixture[str]) -> None:
    with TriggerBoxEmulator() as emulator:
        emulator.go_silent()
        status, _, err = oms(capsys, "identify", "--device", "triggerbox", "--port", emulator.port,
                             "--timeout", "0.3")  # fmt: skip
    assert status == 2
    assert err.startswith(
        f"oms trigger: error: trigger box on {emulator.port}: no reply to IDENTIFY within 0.3 s"
    )


# -- the small parts ------------------------------------------------------------------------


def test_error_log_keeps_the_first_and_counts_the_rest() -> None:
    errors = ErrorLog(max_kept=3)
    threads = [
        threading.Thread(target=lambda: [errors.add("e") for _ in range(100)]) for _ in range(4)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors.count == 400
    assert errors.entries() == ("e", "e", "e", "... and 397 more errors")


def test_rate_limited_log_says_how_many_it_suppressed(caplog: pytest.LogCaptureFixture) -> None:
    logger = logging.getLogger("test.rate_limited")
    limited = RateLimitedLog(logger, interval_s=3600.0)
    with caplog.at_level(logging.WARNING, logger="test.rate_limited"):
        for index in range(1000):
            limited.warning("flood", "bad frame %d", index)
    assert [r.getMessage() for r in caplog.records] == ["bad frame 0"]
    assert limited.suppressed("flood") == 999


def test_an_illegal_verb_names_the_state_and_what_is_legal() -> None:
    table = TransitionTable(
        {"start": Transition(frozenset({TriggerState.ARMED}), TriggerState.RUNNING, "arm first")}
    )
    table.check("start", TriggerState.ARMED, "gen")
    assert table.after("start", TriggerState.ARMED) is TriggerState.RUNNING
    with pytest.raises(
        Exception,
        match=r"^gen: cannot start in state 'configured' \(arm first\); start is legal in: armed$",
    ):
        table.check("start", TriggerState.CONFIGURED, "gen")
