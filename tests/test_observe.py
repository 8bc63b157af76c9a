"""The one observer style: subscriptions, listener lists that survive a failing listener."""

from __future__ import annotations

import logging

import pytest

from trigger.observe import MAX_FAILURES_KEPT, Listeners, Pulse


def test_listeners_are_called_in_order_and_detach():
    seen: list[tuple[str, int]] = []
    listeners: Listeners[Pulse] = Listeners("test source")
    first = listeners.subscribe(lambda p: seen.append(("a", p.index)))
    with listeners.subscribe(lambda p: seen.append(("b", p.index))):
        listeners.emit(Pulse(0, 100))
    listeners.emit(Pulse(1, 200))
    first.close()
    first.close()  # idempotent
    listeners.emit(Pulse(2, 300))
    assert seen == [("a", 0), ("b", 0), ("a", 1)]
    assert not first.active
    assert len(listeners) == 0


def test_a_failing_listener_is_counted_bounded_and_never_stops_the_others(caplog):
    seen: list[int] = []

    def broken(pulse: Pulse) -> None:
        raise RuntimeError(f"camera fault at {pulse.index}")

    listeners: Listeners[Pulse] = Listeners("test source")
    listeners.subscribe(broken)
    listeners.subscribe(lambda p: seen.append(p.index))
    with caplog.at_level(logging.ERROR, logger="trigger.observe"):
        for k in range(MAX_FAILURES_KEPT + 30):
            assert listeners.emit(Pulse(k, k)) == 1
    assert seen == list(range(MAX_FAILURES_KEPT + 30))
    assert listeners.failure_count == MAX_FAILURES_KEPT + 30
    assert len(listeners.failures()) == MAX_FAILURES_KEPT
    assert "camera fault at 0" in listeners.failures()[0]
    # rate-limited: one log line for 50 failures of the same listener in a burst
    assert len([r for r in caplog.records if "listener" in r.getMessage()]) == 1


def test_a_listener_must_be_callable():
    with pytest.raises(TypeError, match=r"^test source: a listener must be callable, got 3$"):
        Listeners("test source").subscribe(3)  # type: ignore[arg-type]


def test_pulse_lateness():
    assert Pulse(3, 1_000, delivered_ns=1_250).lateness_ns == 250
    assert Pulse(3, 1_000).lateness_ns is None
