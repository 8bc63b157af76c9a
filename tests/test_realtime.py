"""Real-time scheduling of the pulse-carrying threads: granted where allowed, a clean fallback where not."""

from __future__ import annotations

import ctypes
import logging
import os
import pathlib
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zmq

from trigger import realtime
from trigger.observe import Pulse
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import LATENESS_WINDOW, TtlWirePublisher, TtlWireReceiver

WAIT_S = 10.0
_PR_GET_TIMERSLACK = 30


def _in_thread(work: Callable[[], object]) -> object:
    """Run ``work`` in a fresh thread (so this test thread's policy never changes); its result."""
    result: list[object] = []
    thread = threading.Thread(target=lambda: result.append(work()), name="realtime-test")
    thread.start()
    thread.join()
    return result[0]


def _policy() -> int:
    """The calling thread's policy, without the SCHED_RESET_ON_FORK flag."""
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK


def _policy_and_slack() -> tuple[int, int]:
    return _policy(), ctypes.CDLL(None).prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)


@pytest.fixture
def fresh_probe(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Forget this process's probe and refusal log, so a test sees the first call's behaviour."""
    monkeypatch.setattr(realtime, "_probed", None)
    monkeypatch.setattr(realtime, "_refusal_logged", False)
    yield


def test_a_thread_that_asks_runs_fifo_where_allowed_else_ordinary_with_a_tight_timer_slack() -> None:
    def ask() -> tuple[bool, tuple[int, int], int]:
        granted = realtime.make_current_thread_realtime("test thread")
        child = _in_thread(lambda: os.sched_getscheduler(0))  # a thread the pulse thread starts
        policy_and_slack = _policy_and_slack()
        realtime.thread_done(granted)
        return granted, policy_and_slack, child

    granted, (policy, slack), child_policy = _in_thread(ask)
    assert granted is realtime.available()
    if granted:
        assert policy == os.SCHED_FIFO
    else:
        assert (policy, slack) == (os.SCHED_OTHER, 1)
    assert child_policy == os.SCHED_OTHER  # SCHED_RESET_ON_FORK: what a listener starts is ordinary
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the asking thread only, never its process


@pytest.fixture
def switch_interval() -> Iterator[None]:
    """Start from the interpreter's default switch interval; restore what was there after."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.005)
    yield
    sys.setswitchinterval(before)


def test_the_gil_switch_interval_is_short_while_a_granted_thread_runs(
    switch_interval: None, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="trigger.realtime")
    first_started, second_started, first_may_end = threading.Event(), threading.Event(), threading.Event()
    seen: dict[str, float] = {}

    def first() -> None:
        granted = realtime.make_current_thread_realtime("bus thread")
        first_started.set()
        first_may_end.wait(WAIT_S)
        seen["first running"] = sys.getswitchinterval()
        realtime.thread_done(granted)
        seen["first ended, second running"] = sys.getswitchinterval()
        seen["granted"] = granted

    def second() -> None:
        first_started.wait(WAIT_S)
        granted = realtime.make_current_thread_realtime("receiver thread")
        second_started.set()
        first_may_end.set()
        threads[0].join()
        realtime.thread_done(granted)

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if seen["granted"]:
        assert seen["first running"] == pytest.approx(realtime.SWITCH_INTERVAL_S)
        assert seen["first ended, second running"] == pytest.approx(realtime.SWITCH_INTERVAL_S)
        assert [r.getMessage() for r in caplog.records] == [
            "bus thread runs real-time; this process's GIL switch interval lowered from 5 ms to 0.1 ms while it runs"
        ]
    assert sys.getswitchinterval() == pytest.approx(0.005)  # the last one ended: given back
    monkeypatch.setenv(realtime.ENV, "0")
    assert _in_thread(lambda: realtime.make_current_thread_realtime("bus thread")) is False
    assert sys.getswitchinterval() == pytest.approx(0.005)  # a refused thread leaves it alone


def test_refused_real_time_falls_back_logs_once_and_never_reaches_libzmq(
    fresh_probe: None, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, tmp_path: pathlib.Path
) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    caplog.set_level(logging.INFO, logger="trigger.realtime")
    assert realtime.available() is False
    assert _in_thread(lambda: (realtime.make_current_thread_realtime("pulse thread"), _policy_and_slack())) == (
        False,
        (os.SCHED_OTHER, 1),
    )
    assert _in_thread(lambda: realtime.make_current_thread_realtime("another thread")) is False
    assert [r.getMessage() for r in caplog.records] == [
        "pulse thread runs at ordinary priority: real-time scheduling is not permitted "
        f"(needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {realtime.PRIORITY}); pulses may be late on a busy host"
    ]
    # libzmq aborts the process when it cannot apply a thread policy: it is never asked to
    options: list[int] = []
    plain_set = zmq.Context.set
    monkeypatch.setattr(zmq.Context, "set", lambda self, option, value: options.append(option) or plain_set(self, option, value))
    assert _io_thread_policies(realtime.wire_context(), tmp_path, os.SCHED_OTHER) == {os.SCHED_OTHER}
    assert zmq.THREAD_SCHED_POLICY not in options and zmq.THREAD_PRIORITY not in options


@pytest.mark.parametrize("value", ["0", "off", "No", "false"])
def test_oms_realtime_off_keeps_every_thread_ordinary(
    value: str, fresh_probe: None, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(realtime.ENV, value)
    caplog.set_level(logging.INFO, logger="trigger.realtime")
    assert not realtime.enabled() and not realtime.available()
    assert _in_thread(lambda: (realtime.make_current_thread_realtime("bus"), _policy())) == (
        False,
        os.SCHED_OTHER,
    )
    assert caplog.records[0].getMessage() == (
        f"bus runs at ordinary priority: real-time scheduling is off ({realtime.ENV}={value}); "
        "pulses may be late on a busy host"
    )


def _io_thread_policies(context: zmq.Context, tmp_path: pathlib.Path, expected: int) -> set[int]:
    """The policies of the libzmq threads ``context`` starts with its first socket (then it is
    closed); each thread sets its policy once it runs, so look until they show ``expected``."""
    def zmq_threads() -> set[pathlib.Path]:
        return {task for task in pathlib.Path("/proc/self/task").iterdir() if _comm(task).startswith("ZMQbg/")}

    before = zmq_threads()
    tick = threading.Event()
    try:
        sock = context.socket(zmq.PUB)  # starts the I/O threads: they must come up, not abort
        sock.bind(f"ipc://{tmp_path}/ctx")
        for _ in range(200):
            policies = {os.sched_getscheduler(int(task.name)) for task in zmq_threads() - before}
            if policies == {expected}:
                break
            tick.wait(0.005)
        sock.close(0)
    finally:
        context.term()
    return policies


def _comm(task: pathlib.Path) -> str:
    try:
        return (task / "comm").read_text().strip()
    except OSError:  # the thread ended
        return ""


def test_a_wire_context_runs_its_io_threads_at_the_granted_policy(tmp_path: pathlib.Path) -> None:
    expected = os.SCHED_FIFO if realtime.available() else os.SCHED_OTHER
    assert _io_thread_policies(realtime.wire_context(), tmp_path, expected) == {expected}


def test_a_pulse_thread_that_falls_behind_gives_up_real_time_until_it_keeps_up(
    switch_interval: None, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    calls: list[str] = []
    monkeypatch.setattr(realtime, "available", lambda: True)
    monkeypatch.setattr(realtime, "_set_fifo", lambda: calls.append("fifo") or True)
    monkeypatch.setattr(realtime, "_set_ordinary", lambda: calls.append("ordinary") or True)
    caplog.set_level(logging.INFO, logger="trigger.realtime")
    priority = realtime.PulseThreadPriority("emulator pulses")
    assert priority.start() and calls == ["fifo"]
    for _ in range(realtime.BEHIND_LIMIT - 1):
        priority.note(overdue=True)
    priority.note(overdue=False)  # one on time: the count of overdue pulses starts again
    for _ in range(realtime.BEHIND_LIMIT - 1):
        priority.note(overdue=True)
    assert calls == ["fifo"] and priority.realtime
    priority.note(overdue=True)
    assert calls == ["fifo", "ordinary"] and not priority.realtime
    for _ in range(5):
        priority.note(overdue=True)  # still behind: nothing more to do
    priority.note(overdue=False)
    assert calls == ["fifo", "ordinary", "fifo"] and priority.realtime
    priority.stop()
    assert sys.getswitchinterval() == pytest.approx(0.005)
    assert [r.getMessage() for r in caplog.records if "overdue" in r.getMessage()] == [
        f"emulator pulses: {realtime.BEHIND_LIMIT} pulses in a row overdue, it cannot keep up; "
        "ordinary priority until it does"
    ]


@pytest.mark.system
def test_the_sim_bus_pulse_thread_runs_at_the_granted_policy_and_pulse_0_starts_the_clock() -> None:
    bus = SimulatedTriggerBus()
    seen: list[tuple[Pulse, int]] = []
    bus.subscribe(lambda pulse: seen.append((pulse, _policy())))
    try:
        bus.configure(TriggerConfig(rate_hz=200.0))
        bus.arm()
        before = bus.clock.now_ns()
        bus.start(5)
        after = bus.clock.now_ns()
        assert bus.wait_until_stopped(WAIT_S)
    finally:
        bus.close()
    expected_policy = os.SCHED_FIFO if realtime.available() else os.SCHED_OTHER
    assert [(p.index, policy) for p, policy in seen] == [(k, expected_policy) for k in range(5)]
    t0 = seen[0][0].edge_time_ns
    assert before <= t0 <= after  # time 0 is taken once the thread runs, before start() returns
    assert [p.edge_time_ns - t0 for p, _ in seen] == [k * 5_000_000 for k in range(5)]


def test_recent_timings_are_the_newest_window_oldest_first(tmp_path: pathlib.Path) -> None:
    endpoint = f"ipc://{tmp_path}/wire"
    total = LATENESS_WINDOW + 10
    with TtlWirePublisher(endpoint) as publisher, TtlWireReceiver(endpoint) as receiver:
        assert publisher.wait_for_subscribers(1, WAIT_S)
        done: list[bool] = []
        waiter = threading.Thread(target=lambda: done.append(receiver.wait_for_pulses(3, WAIT_S)))
        waiter.start()  # two waiters with different counts: each is woken at its own
        sent_from = time.monotonic_ns()
        for k in range(total):
            publisher.publish(Pulse(k, -k * 10**12))  # lateness = delivery time + k * 1e12 ns
        assert receiver.wait_for_pulses(total, WAIT_S)
        delivered_by = time.monotonic_ns()
        waiter.join()
        lateness, transport = receiver.recent_timings()
    assert done == [True]
    assert lateness.shape == transport.shape == (LATENESS_WINDOW,)
    steps = np.diff(lateness) // 10**12
    assert np.all(steps == 1)  # oldest first, consecutive pulses
    assert sent_from <= lateness[0] - 10 * 10**12 <= delivered_by  # the 10 oldest fell out
    assert np.all(transport > 0) and np.all(transport < lateness)
