"""The simulated trigger bus: lifecycle, exact counts, manual clock; one real-time run."""

from __future__ import annotations

import logging
import threading

import pytest

from trigger.observe import Pulse, Subscription
from trigger.protocol import (
    TriggerConfig,
    TriggerConfigurationError,
    TriggerError,
    TriggerGenerator,
    TriggerState,
)
from trigger.sim_bus import IDENTITY, SimulatedTriggerBus
from trigger.sim_clock import ManualClock

START_NS = 1_000_000_000


class Recorder:
    def __init__(self) -> None:
        self.pulses: list[tuple[int, int]] = []

    def __call__(self, pulse: Pulse) -> None:
        self.pulses.append((pulse.index, pulse.edge_time_ns))


@pytest.fixture
def bus() -> SimulatedTriggerBus:
    bus = SimulatedTriggerBus(clock="manual", manual_start_ns=START_NS)
    yield bus
    bus.close()


def configured(bus: SimulatedTriggerBus, rate_hz: float = 30.0) -> Recorder:
    recorder = Recorder()
    bus.subscribe(recorder)
    bus.configure(TriggerConfig(rate_hz=rate_hz))
    bus.arm()
    return recorder


def test_conforms_to_the_trigger_generator_protocol(bus: SimulatedTriggerBus) -> None:
    assert isinstance(bus, TriggerGenerator)
    assert bus.identify() == IDENTITY
    assert bus.status().state is TriggerState.IDLE


def test_arm_before_configure_is_refused(bus: SimulatedTriggerBus) -> None:
    with pytest.raises(
        TriggerError,
        match=(
            r"^simulated trigger bus: cannot arm in state 'idle' \(configure first\); "
            r"arm is legal in: armed, configured$"
        ),
    ):
        bus.arm()


def test_arm_is_ready_but_silent(bus: SimulatedTriggerBus) -> None:
    recorder = configured(bus)
    assert bus.status().state is TriggerState.ARMED
    assert bus.advance(3) == 0
    assert recorder.pulses == []


def test_exact_burst_on_absolute_deadlines(bus: SimulatedTriggerBus) -> None:
    recorder = configured(bus, rate_hz=30.0)
    bus.start(pulses=5)
    assert bus.status().running
    assert bus.advance(8) == 5  # the burst ends first
    assert recorder.pulses == [(k, START_NS + round(k * 1e9 / 30.0)) for k in range(5)]
    status = bus.status()
    assert (status.state, status.pulses_requested, status.pulses_emitted) == (
        TriggerState.CONFIGURED,
        5,
        5,
    )
    assert status.counts_pulses and status.rate_hz == 30.0
    assert bus.wait_until_stopped(0.0)


def test_pulse_indices_restart_at_every_start(bus: SimulatedTriggerBus) -> None:
    recorder = configured(bus)
    bus.start(pulses=2)
    bus.advance(2)
    bus.arm()
    bus.start()
    bus.advance(3)
    assert [index for index, _ in recorder.pulses] == [0, 1, 0, 1, 2]
    assert bus.status().pulses_emitted == 3
    assert bus.status().pulses_requested is None


def test_advance_time_fires_every_pulse_due(bus: SimulatedTriggerBus) -> None:
    recorder = configured(bus, rate_hz=100.0)
    bus.start()
    assert bus.advance_time_ns(25_000_000) == 3  # pulses at 0, 10 and 20 ms
    assert bus.clock.now_ns() == START_NS + 25_000_000
    assert bus.advance_time_ns(5_000_000) == 1  # the one at 30 ms
    assert [t - START_NS for _, t in recorder.pulses] == [0, 10_000_000, 20_000_000, 30_000_000]


def test_stop_is_safe_in_any_state_and_ends_the_train(bus: SimulatedTriggerBus) -> None:
    bus.stop()
    recorder = configured(bus)
    bus.start()
    bus.advance(2)
    bus.stop()
    bus.stop()
    assert bus.status().state is TriggerState.CONFIGURED
    assert bus.advance(2) == 0
    assert len(recorder.pulses) == 2 and bus.status().pulses_emitted == 2


def test_start_while_running_and_configure_while_running_are_refused(
    bus: SimulatedTriggerBus,
) -> None:
    configured(bus)
    bus.start()
    with pytest.raises(
        TriggerError,
        match=r"^simulated trigger bus: cannot start in state 'running'; start is legal in: armed, configured$",
    ):
        bus.start()
    with pytest.raises(
        TriggerError,
        match=(
            r"^simulated trigger bus: cannot configure in state 'running'; "
            r"configure is legal in: armed, configured, fault, idle$"
        ),
    ):
        bus.configure(TriggerConfig(rate_hz=10.0))


@pytest.mark.parametrize("pulses", [0, -3, 2.5, True])
def test_bad_burst_length_is_refused(bus: SimulatedTriggerBus, pulses: object) -> None:
    configured(bus)
    with pytest.raises(
        TriggerConfigurationError,
        match=(
            r"^simulated trigger bus: the number of pulses must be a whole number >= 1 "
            rf"\(leave it out to free-run\), got {pulses!r}$"
        ),
    ):
        bus.start(pulses=pulses)  # type: ignore[arg-type]
    assert bus.status().state is TriggerState.ARMED


def test_failing_subscriber_is_recorded_and_the_line_keeps_pulsing(
    bus: SimulatedTriggerBus, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(pulse: Pulse) -> None:
        raise RuntimeError(f"camera fault at {pulse.index}")

    bus.subscribe(broken)
    recorder = configured(bus)
    bus.start()
    with caplog.at_level(logging.ERROR, logger="trigger.observe"):
        assert bus.advance(2) == 2
    assert len(recorder.pulses) == 2
    errors = bus.status().errors
    assert len(errors) == 2 and "RuntimeError('camera fault at 1')" in errors[1]
    assert "simulated trigger bus: listener" in caplog.text and "Pulse(index=0" in caplog.text


def test_closing_the_subscription_stops_delivery(bus: SimulatedTriggerBus) -> None:
    recorder = Recorder()
    subscription = bus.subscribe(recorder)
    assert isinstance(subscription, Subscription)
    bus.configure(TriggerConfig(rate_hz=30.0))
    bus.arm()
    bus.start()
    bus.advance(1)
    subscription.close()
    bus.advance(1)
    assert len(recorder.pulses) == 1
    subscription.close()  # closing twice is harmless
    assert not subscription.active


def test_closed_bus_refuses_work(bus: SimulatedTriggerBus) -> None:
    bus.close()
    assert bus.status().state is TriggerState.CLOSED
    with pytest.raises(
        TriggerError,
        match=(
            r"^simulated trigger bus: cannot identify in state 'closed'; "
            r"identify is legal in: armed, configured, fault, idle, running$"
        ),
    ):
        bus.identify()
    with pytest.raises(
        TriggerError,
        match=(
            r"^simulated trigger bus: cannot configure in state 'closed'; "
            r"configure is legal in: armed, configured, fault, idle$"
        ),
    ):
        bus.configure(TriggerConfig())
    bus.close()


def test_manual_only_verbs_refused_on_the_realtime_clock() -> None:
    bus = SimulatedTriggerBus()
    try:
        with pytest.raises(
            TriggerError,
            match=r"^simulated trigger bus: advance needs clock='manual', this bus runs on 'realtime'$",
        ):
            bus.advance(1)
        with pytest.raises(
            TriggerConfigurationError,
            match=r"^simulated trigger bus: rate_hz must be <= 10000 with the realtime clock, got 20000\.0$",
        ):
            bus.configure(TriggerConfig(rate_hz=20000.0))
    finally:
        bus.close()


def test_bad_clock_name_is_refused() -> None:
    with pytest.raises(
        ValueError, match=r"^trigger bus clock must be 'realtime' or 'manual', got 'wall'$"
    ):
        SimulatedTriggerBus(clock="wall")  # type: ignore[arg-type]


def test_manual_clock_never_goes_back() -> None:
    clock = ManualClock(100)
    calls: list[int] = []
    clock.add_listener(lambda: calls.append(clock.now_ns()))
    clock.advance_ns(50)
    clock.advance_to(150)  # no jump: no call
    assert calls == [150]
    with pytest.raises(ValueError, match=r"^manual clock cannot go back from 150 ns to 120 ns$"):
        clock.advance_to(120)


def test_pulse_high_time_follows_the_duty_cycle(bus: SimulatedTriggerBus) -> None:
    assert bus.pulse_high_ns is None
    bus.configure(TriggerConfig(rate_hz=50.0, duty_cycle=0.25))
    assert bus.pulse_high_ns == 5_000_000


def _bus_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "sim-trigger-bus"]


@pytest.mark.system
def test_realtime_burst_counts_exactly_and_joins_its_thread() -> None:
    bus = SimulatedTriggerBus()
    recorder = Recorder()
    bus.subscribe(recorder)
    try:
        bus.configure(TriggerConfig(rate_hz=200.0))
        bus.arm()
        bus.start(pulses=20)
        assert bus.wait_until_stopped(10.0)
        assert bus.status().pulses_emitted == 20
        assert [index for index, _ in recorder.pulses] == list(range(20))
        t0 = recorder.pulses[0][1]
        assert [t - t0 for _, t in recorder.pulses] == [round(k * 1e9 / 200.0) for k in range(20)]
        # free-running until stopped: the count is still exact
        bus.arm()
        bus.start()
        third = threading.Event()
        bus.subscribe(lambda pulse: third.set() if pulse.index >= 2 else None)
        assert third.wait(10.0)
        bus.stop()
        assert bus.status().pulses_emitted == len(recorder.pulses) - 20 >= 3
    finally:
        bus.close()
    assert _bus_threads() == []


@pytest.mark.system
def test_a_subscriber_may_stop_the_realtime_bus_from_its_callback() -> None:
    bus = SimulatedTriggerBus()
    seen: list[int] = []

    def stop_at_third(pulse: Pulse) -> None:
        seen.append(pulse.index)
        if pulse.index == 2:
            bus.stop()

    bus.subscribe(stop_at_third)
    try:
        bus.configure(TriggerConfig(rate_hz=200.0))
        bus.arm()
        bus.start()
        assert bus.wait_until_stopped(10.0)
    finally:
        bus.close()
    assert seen == [0, 1, 2]
    assert bus.status().pulses_emitted == 3
    assert _bus_threads() == []
