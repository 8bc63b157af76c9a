"""The simulated TTL wire: pulses from one source to receivers in this and other processes."""

from __future__ import annotations

import contextlib
import json
import pathlib
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest
import zmq

from trigger.factory import open_generator
from trigger.observe import Listeners, Pulse, Subscription
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import (
    KIND_BEACON,
    KIND_PULSE,
    MissedPulses,
    TtlWireError,
    TtlWirePublisher,
    TtlWireReceiver,
    _pack,
)

WAIT_S = 10.0
FAST_BEACON_S = 0.02



@pytest.fixture(autouse=True)
def no_threads_left():
    """Every endpoint a test opens is closed again: no I/O, handler or beacon thread stays."""
    yield
    left = [t.name for t in threading.enumerate() if t.name.startswith(("ttl-wire",))]
    assert left == []

@pytest.fixture
def endpoint(tmp_path: pathlib.Path) -> str:
    return f"ipc://{tmp_path}/wire"


@pytest.fixture
def publisher(endpoint: str) -> Iterator[TtlWirePublisher]:
    with TtlWirePublisher(endpoint, beacon_interval_s=FAST_BEACON_S) as pub:
        yield pub


@pytest.fixture
def receiver(endpoint: str, publisher: TtlWirePublisher) -> Iterator[TtlWireReceiver]:
    with TtlWireReceiver(endpoint) as r:
        assert r.wait_connected(WAIT_S)
        yield r


@contextlib.contextmanager
def raw_publisher(endpoint: str) -> Iterator[zmq.Socket]:
    """A bare PUB to send crafted wire messages (a lossy cable, a confused source)."""
    context = zmq.Context()
    sock = context.socket(zmq.XPUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(endpoint)
    try:
        yield sock
    finally:
        sock.close(0)
        context.term()


def _collect(receiver: TtlWireReceiver) -> tuple[list[Pulse], list[MissedPulses]]:
    pulses: list[Pulse] = []
    missed: list[MissedPulses] = []
    receiver.subscribe(pulses.append)
    receiver.subscribe_missed(missed.append)
    return pulses, missed


def test_pulses_arrive_in_order_stamped_with_their_scheduled_edge(
    publisher: TtlWirePublisher, receiver: TtlWireReceiver
) -> None:
    pulses, missed = _collect(receiver)
    for k in range(50):
        publisher.publish(Pulse(k, 1_000_000 + k * 33_333_333))
    assert receiver.wait_for_pulses(50, WAIT_S)
    assert [(p.index, p.edge_time_ns) for p in pulses] == [(k, 1_000_000 + k * 33_333_333) for k in range(50)]
    assert all(p.delivered_ns is not None for p in pulses) and missed == []
    stats = receiver.stats()
    assert (stats.received, stats.missed, stats.runs, stats.last_index, stats.publisher_alive) == (50, 0, 1, 49, True)
    assert stats.lateness_max_ns == max(p.lateness_ns for p in pulses)


def test_a_pulse_that_does_not_arrive_is_a_counted_gap(endpoint: str) -> None:
    with raw_publisher(endpoint) as pub, TtlWireReceiver(endpoint) as receiver:
        pulses, missed = _collect(receiver)
        while not receiver.wait_connected(0.01):
            pub.send(_pack(KIND_BEACON, 0, 0, 0))
        for index in (0, 1, 2, 5, 6):  # 3 and 4 lost on the way
            pub.send(_pack(KIND_PULSE, 1, index, index * 10))
        pub.send(_pack(KIND_BEACON, 1, 8, 60))  # the source says 8 went out: 7 is lost too
        assert receiver.wait_for_pulses(5, WAIT_S)
        assert _eventually(lambda: receiver.stats().missed == 3)
    assert [p.index for p in pulses] == [0, 1, 2, 5, 6]
    assert missed == [MissedPulses(1, 3, 4), MissedPulses(1, 7, 7)]
    assert receiver.stats().missed == 3


def test_stale_duplicates_and_garbage_are_dropped_never_delivered(endpoint: str) -> None:
    with raw_publisher(endpoint) as pub, TtlWireReceiver(endpoint) as receiver:
        pulses, _ = _collect(receiver)
        while not receiver.wait_connected(0.01):
            pub.send(_pack(KIND_BEACON, 0, 0, 0))
        for data in (
            _pack(KIND_PULSE, 1, 0, 0),
            b"garbage",
            _pack(KIND_PULSE, 1, 1, 10),
            _pack(KIND_PULSE, 1, 1, 10),  # duplicated
            _pack(KIND_PULSE, 1, 0, 0),  # out of order
            b"XXXX" + _pack(KIND_PULSE, 1, 2, 20)[4:],
            _pack(KIND_PULSE, 1, 2, 20),
        ):
            pub.send(data)
        assert receiver.wait_for_pulses(3, WAIT_S)
        stats = receiver.stats()
    assert [p.index for p in pulses] == [0, 1, 2]
    assert (stats.stale, stats.malformed, stats.missed) == (2, 2, 0)


def test_a_restarted_source_starts_a_new_run_from_index_0(
    publisher: TtlWirePublisher, receiver: TtlWireReceiver
) -> None:
    pulses, missed = _collect(receiver)
    for run_length in (3, 4):
        for k in range(run_length):
            publisher.publish(Pulse(k, k))
    assert receiver.wait_for_pulses(7, WAIT_S)
    assert [p.index for p in pulses] == [0, 1, 2, 0, 1, 2, 3] and missed == []
    assert receiver.stats().runs == 2


def test_a_receiver_that_joins_mid_run_has_missed_nothing(endpoint: str) -> None:
    with raw_publisher(endpoint) as pub, TtlWireReceiver(endpoint) as receiver:
        pulses, missed = _collect(receiver)
        index = 500
        while not receiver.wait_connected(0.005):
            pub.send(_pack(KIND_PULSE, 3, index, index))
            index += 1
        pub.send(_pack(KIND_PULSE, 3, index, index))
        assert receiver.wait_for_pulses(2, WAIT_S)
    assert missed == [] and [p.index for p in pulses] == list(range(pulses[0].index, index + 1))


def test_the_receiver_sees_the_publisher_go_quiet(endpoint: str) -> None:
    publisher = TtlWirePublisher(endpoint, beacon_interval_s=FAST_BEACON_S)
    with TtlWireReceiver(endpoint, alive_timeout_s=0.1) as receiver:
        assert receiver.wait_connected(WAIT_S)
        assert receiver.stats().publisher_alive
        publisher.close()
        assert _eventually(lambda: not receiver.stats().publisher_alive)


def test_the_publisher_counts_its_subscribers(publisher: TtlWirePublisher, endpoint: str) -> None:
    with TtlWireReceiver(endpoint) as first:
        with TtlWireReceiver(endpoint):
            assert publisher.wait_for_subscribers(2, WAIT_S)
        assert first.wait_connected(WAIT_S)
        assert _eventually(lambda: publisher.subscribers == 1)
    assert _eventually(lambda: publisher.subscribers == 0)  # a receiver gone unsubscribes
    assert not publisher.wait_for_subscribers(1, 0.05)


def _eventually(condition, timeout_s: float = WAIT_S) -> bool:
    tick = threading.Event()
    for _ in range(int(timeout_s / 0.005)):
        if condition():
            return True
        tick.wait(0.005)
    return condition()


def test_the_bus_and_any_subscribe_source_attach(
    publisher: TtlWirePublisher, receiver: TtlWireReceiver
) -> None:
    pulses, _ = _collect(receiver)
    bus = SimulatedTriggerBus(clock="manual")
    bus.configure(TriggerConfig(rate_hz=100.0))
    bus.start()
    with publisher.attach(bus):
        bus.advance(2)
    bus.advance(1)  # detached: not on the wire

    class OtherSource:  # anything with subscribe(listener(Pulse)) -> Subscription
        listeners: Listeners[Pulse] = Listeners("other source")

        def subscribe(self, listener):
            return self.listeners.subscribe(listener)

    source = OtherSource()
    subscription = publisher.attach(source)
    assert isinstance(subscription, Subscription)
    source.listeners.emit(Pulse(0, 5))
    subscription.close()
    source.listeners.emit(Pulse(1, 6))
    assert receiver.wait_for_pulses(3, WAIT_S)
    assert [(p.index, p.edge_time_ns) for p in pulses] == [
        (0, bus.clock.now_ns() - 20_000_000),
        (1, bus.clock.now_ns() - 10_000_000),
        (0, 5),
    ]
    with pytest.raises(TypeError, match=r"^ttl-wire: 42 is not a pulse source \(it has no subscribe\)$"):
        publisher.attach(42)


def test_bad_endpoints_are_named() -> None:
    with pytest.raises(TtlWireError, match=r"^ttl-wire: cannot bind 'tcp://nowhere:x': "):
        TtlWirePublisher("tcp://nowhere:x")
    with pytest.raises(TtlWireError, match=r"^ttl-wire receiver: cannot connect to 'bogus://x': "):
        TtlWireReceiver("bogus://x")
    with pytest.raises(ValueError, match=r"^ttl-wire: beacon_interval_s must be > 0, got 0$"):
        TtlWirePublisher("ipc:///tmp/unused", beacon_interval_s=0)


# -- across processes ------------------------------------------------------------------------------


@contextlib.contextmanager
def listener_process(endpoint: str, pulses: int) -> Iterator[subprocess.Popen[str]]:
    """``python -m trigger.ttl_wire listen``: it says 'connected' once it hears the wire."""
    child = subprocess.Popen(
        [sys.executable, "-m", "trigger.ttl_wire", "listen", endpoint, "--pulses", str(pulses), "--timeout", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline().strip()
        assert line == "connected", child.stderr.read() if child.stderr else line
        yield child
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
        for stream in (child.stdout, child.stderr):
            if stream is not None:
                stream.close()


def _result(child: subprocess.Popen[str]) -> dict:
    assert child.stdout is not None
    out = child.stdout.read()
    assert child.wait(timeout=30) == 0, out
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.system
def test_the_sim_bus_reaches_receivers_in_two_other_processes(endpoint: str) -> None:
    bus = open_generator("sim", None)
    with TtlWirePublisher(endpoint, beacon_interval_s=FAST_BEACON_S) as publisher, publisher.attach(bus):
        with listener_process(endpoint, 60) as first, listener_process(endpoint, 60) as second:
            assert publisher.wait_for_subscribers(2, WAIT_S)
            bus.configure(TriggerConfig(rate_hz=300.0))
            bus.arm()
            bus.start(60)
            assert bus.wait_until_stopped(WAIT_S)
            results = [_result(first), _result(second)]
        bus.close()
    for result in results:
        assert (result["received"], result["missed"], result["last_index"], result["runs"]) == (60, 0, 59, 1)
        assert result["lateness_p50_ns"] >= 0


@contextlib.contextmanager
def oms_trigger_emulate_on_the_wire(device: str, endpoint: str) -> Iterator[str]:
    """``oms trigger emulate --device D --wire ENDPOINT`` in a child; yields the pty."""
    child = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "trigger", "emulate", "--device", device, "--wire", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        port = child.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), child.stderr.read() if child.stderr else port
        yield port
    finally:
        child.terminate()
        assert child.wait(timeout=10) == 0
        for stream in (child.stdout, child.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.system
@pytest.mark.parametrize("device", ["triggerbox", "agilent33120a"])
def test_a_real_driver_starts_an_emulator_whose_pulses_reach_another_process(device: str, endpoint: str) -> None:
    pulses = 25
    with oms_trigger_emulate_on_the_wire(device, endpoint) as port, TtlWireReceiver(endpoint) as receiver:
        seen, missed = _collect(receiver)
        assert receiver.wait_connected(WAIT_S)  # the emulator's beacons: the wire is up
        generator = open_generator(device, port)
        try:
            generator.configure(TriggerConfig(rate_hz=200.0))
            generator.arm()
            generator.start(pulses)
            assert receiver.wait_for_pulses(pulses, WAIT_S)
            idle = threading.Event()
            idle.wait(0.1)  # no pulse beyond the burst may follow (a check, not a handshake)
        finally:
            generator.close()
    assert [p.index for p in seen] == list(range(pulses)) and missed == []
    assert receiver.stats().received == pulses


@pytest.mark.system
def test_oms_trigger_start_sim_on_the_wire_waits_for_its_receivers(endpoint: str) -> None:
    child = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "trigger", "start", "--device", "sim", "--rate", "200",
         "--pulses", "30", "--wire", endpoint, "--subscribers", "1", "--timeout", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        with TtlWireReceiver(endpoint) as receiver:
            seen, missed = _collect(receiver)
            assert receiver.wait_for_pulses(30, 30.0)
        out, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 0, err
    assert "done: configured: 200 Hz, 30 pulses requested, 30 emitted" in out
    assert [p.index for p in seen] == list(range(30)) and missed == []


def test_oms_trigger_start_wire_is_for_the_sim_bus_only(capsys: pytest.CaptureFixture[str]) -> None:
    from global_server import cli

    status = cli.main(["trigger", "start", "--device", "triggerbox", "--port", "/dev/null", "--wire", "ipc:///tmp/x"])
    assert status == 2
    assert capsys.readouterr().err.strip() == (
        "oms trigger: error: --wire publishes the in-process sim bus only; for 'triggerbox' give "
        "'oms trigger emulate --device triggerbox --wire ipc:///tmp/x' instead"
    )
