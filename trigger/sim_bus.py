"""The simulated trigger bus: a TriggerGenerator whose TTL line is a list of listeners.

Simulated cameras ``subscribe(listener)`` (``trigger.observe``); the bus calls every
listener with a ``Pulse`` once per pulse. Pulse ``k`` of a run is scheduled at
``t0 + round(k · period)`` on absolute deadlines, so lateness never accumulates into
drift, and the time handed to subscribers is that scheduled time (the edge of the
simulated hardware), not the moment a loaded host got round to calling back.

Two clocks:

- ``clock="realtime"``: a thread emits the pulses on ``time.monotonic_ns``. It runs
  ``SCHED_FIFO`` where the host allows (``trigger.realtime``): an ordinary thread on a
  busy host wakes milliseconds late. It sleeps to ``spin_ns`` before each deadline, then
  busy-waits the rest (a sleep overshoots by tens of µs even at real-time priority); the
  spin is capped at a quarter period so a fast train never turns into a busy loop.
- ``clock="manual"``: nothing runs by itself; ``advance(n_pulses)`` or
  ``advance_time_ns(dt)`` fire pulses synchronously with synthetic times, so tests
  never sleep and are exactly reproducible.

The bus counts its pulses exactly (``status().pulses_emitted``), like a counting
trigger box. Pulse indices restart at 0 on every ``arm``/``start``.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

from trigger import realtime
from trigger.observe import Listeners, Pulse, PulseListener, Subscription
from trigger.protocol import (
    TriggerConfig,
    TriggerConfigurationError,
    TriggerError,
    TriggerState,
    TriggerStatus,
)
from trigger.sim_clock import ManualClock, MonotonicClock, SimClock
from trigger.transitions import Transition, TransitionTable

logger = logging.getLogger(__name__)

IDENTITY = "OpenMonkeyStudio,SimulatedTriggerBus,SIM-TRIG-0001,1.0"
MAX_REALTIME_RATE_HZ = 10_000.0  # a thread cannot honour deadlines much finer than 100 µs
DEFAULT_SPIN_NS = 200_000  # busy-wait the last 200 µs before a deadline: Event.wait overshoots

# Which states each verb may be called from, and where it leads. stop and close are legal
# everywhere; a burst that ends returns RUNNING to CONFIGURED by itself.
_OPEN = frozenset(set(TriggerState) - {TriggerState.CLOSED})
TRANSITIONS = TransitionTable({
    "identify": Transition(_OPEN, None),
    "configure": Transition(
        frozenset({TriggerState.IDLE, TriggerState.CONFIGURED, TriggerState.ARMED, TriggerState.FAULT}),
        TriggerState.CONFIGURED,
    ),
    "arm": Transition(frozenset({TriggerState.CONFIGURED, TriggerState.ARMED}), TriggerState.ARMED),
    "start": Transition(frozenset({TriggerState.CONFIGURED, TriggerState.ARMED}), TriggerState.RUNNING),
})
DEVICE = "simulated trigger bus"


class SimulatedTriggerBus:
    """A pulse train delivered to in-process subscribers; see the module docstring."""

    def __init__(
        self,
        clock: Literal["realtime", "manual"] = "realtime",
        *,
        manual_start_ns: int = 1_000_000_000,
        spin_ns: int = DEFAULT_SPIN_NS,
    ) -> None:
        if clock not in ("realtime", "manual"):
            raise ValueError(f"trigger bus clock must be 'realtime' or 'manual', got {clock!r}")
        if spin_ns < 0:
            raise ValueError(f"trigger bus spin_ns must be >= 0, got {spin_ns!r}")
        self.clock_mode = clock
        self.clock: SimClock = (
            ManualClock(manual_start_ns) if clock == "manual" else MonotonicClock()
        )
        self._spin_ns = spin_ns
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)
        self._listeners: Listeners[Pulse] = Listeners(DEVICE)
        self._state = TriggerState.IDLE
        self._config: TriggerConfig | None = None
        self._pulses_requested: int | None = None
        self._emitted = 0
        self._t0_ns = 0
        self._max_lateness_ns = 0
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None

    # --- wiring -------------------------------------------------------------------------

    def subscribe(self, listener: PulseListener) -> Subscription:
        """Wire a camera input to the bus: ``listener(Pulse)`` per pulse, until the
        returned subscription is closed.

        Listeners run on the bus thread (realtime) or inside ``advance`` (manual) and
        must return quickly: a slow listener delays the listeners of the next pulse
        (never the scheduled pulse times). One that raises is logged and counted in
        ``status().errors``; the line goes on.
        """
        return self._listeners.subscribe(listener)

    @property
    def config(self) -> TriggerConfig | None:
        return self._config

    @property
    def pulse_high_ns(self) -> int | None:
        """How long the line stays high (the falling edge comes this long after a pulse)."""
        config = self._config
        return None if config is None else round(config.duty_cycle * 1e9 / config.rate_hz)

    # --- TriggerGenerator ---------------------------------------------------------------

    def identify(self) -> str:
        with self._lock:
            TRANSITIONS.check("identify", self._state, DEVICE)
        return IDENTITY

    def configure(self, config: TriggerConfig) -> None:
        if self.clock_mode == "realtime" and config.rate_hz > MAX_REALTIME_RATE_HZ:
            raise TriggerConfigurationError(
                f"{DEVICE}: rate_hz must be <= {MAX_REALTIME_RATE_HZ:g} with the "
                f"realtime clock, got {config.rate_hz!r}"
            )
        with self._lock:
            self._transition("configure")
            self._config = config

    def arm(self) -> None:
        with self._lock:
            self._transition("arm")
            self._emitted = 0
            self._pulses_requested = None

    def start(self, pulses: int | None = None) -> None:
        if pulses is not None and (
            not isinstance(pulses, int) or isinstance(pulses, bool) or pulses < 1
        ):
            raise TriggerConfigurationError(
                f"{DEVICE}: the number of pulses must be a whole number >= 1 "
                f"(leave it out to free-run), got {pulses!r}"
            )
        with self._lock:
            self._check("start")
        self._join_finished_thread()  # the last run's thread, ended or ending
        with self._lock:
            self._transition("start")
            self._pulses_requested = pulses
            self._emitted = 0
            self._max_lateness_ns = 0
            self._t0_ns = self.clock.now_ns()
            ready: threading.Event | None = None
            if self.clock_mode == "realtime":
                # A fresh event per run: a late-finishing thread can never see the next run's.
                self._stop_event = threading.Event()
                ready = threading.Event()
                self._thread = threading.Thread(
                    target=self._run_realtime,
                    args=(self._stop_event, ready),
                    name="sim-trigger-bus",
                    daemon=True,
                )
                self._thread.start()
        if ready is not None:
            # The run's time 0 is when its thread runs, at its priority: a thread that has
            # just been created waits for a CPU as an ordinary one (ms on a busy host), and
            # pulse 0, due at once, would carry that wait.
            ready.wait()

    def stop(self) -> None:
        self._stop_event.set()
        self._join_finished_thread()
        with self._lock:
            if self._state in (TriggerState.RUNNING, TriggerState.ARMED):
                self._state = TriggerState.CONFIGURED
                self._done.notify_all()

    def status(self) -> TriggerStatus:
        with self._lock:
            config = self._config
            detail = f"{self.clock_mode} clock"
            if self.clock_mode == "realtime" and self._emitted:
                detail += f", max lateness {self._max_lateness_ns / 1e6:.3f} ms"
            return TriggerStatus(
                state=self._state,
                rate_hz=None if config is None else config.rate_hz,
                pulses_requested=self._pulses_requested,
                pulses_emitted=self._emitted,
                counts_pulses=True,
                errors=tuple(self._listeners.failures()),
                detail=detail,
            )

    def close(self) -> None:
        """Stop and close. Unlike a hardware generator the train stops: it lives in this process."""
        self.stop()
        with self._lock:
            self._state = TriggerState.CLOSED
            self._done.notify_all()

    # --- waiting and the manual clock ---------------------------------------------------

    def wait_until_stopped(self, timeout_s: float | None) -> bool:
        """The "burst done" handshake: block until the output is off (a burst ended, or
        stop/close) and return True; False when ``timeout_s`` passed first (None: no limit).
        """
        with self._lock:
            return self._done.wait_for(lambda: self._state is not TriggerState.RUNNING, timeout_s)

    def advance(self, n_pulses: int) -> int:
        """Manual clock: fire the next ``n_pulses`` pulses now; returns how many fired.

        Fewer fire where a burst ends first. The clock moves to each pulse's time.
        """
        clock = self._require_manual("advance")
        if not isinstance(n_pulses, int) or n_pulses < 0:
            raise ValueError(
                f"trigger bus advance: n_pulses must be an integer >= 0, got {n_pulses!r}"
            )
        fired = 0
        while fired < n_pulses and self._state is TriggerState.RUNNING:
            # an overdue pulse (the clock was moved on directly) fires at once, as in real time
            clock.advance_to(max(clock.now_ns(), self._pulse_time_ns(self._emitted)))
            self._fire_next()
            fired += 1
        return fired

    def advance_time_ns(self, duration_ns: int) -> int:
        """Manual clock: move time on by ``duration_ns``, firing every pulse due; returns how many."""
        clock = self._require_manual("advance_time_ns")
        if duration_ns < 0:
            raise ValueError(
                f"trigger bus advance_time_ns: duration_ns must be >= 0, got {duration_ns!r}"
            )
        target_ns = clock.now_ns() + duration_ns
        fired = 0
        while (
            self._state is TriggerState.RUNNING and self._pulse_time_ns(self._emitted) <= target_ns
        ):
            clock.advance_to(self._pulse_time_ns(self._emitted))
            self._fire_next()
            fired += 1
        clock.advance_to(target_ns)
        return fired

    # --- internals ----------------------------------------------------------------------

    def _require_manual(self, verb: str) -> ManualClock:
        if not isinstance(self.clock, ManualClock):
            raise TriggerError(
                f"{DEVICE}: {verb} needs clock='manual', this bus runs on {self.clock_mode!r}"
            )
        return self.clock

    def _check(self, verb: str) -> None:
        """Raise unless ``verb`` is legal now, naming it and the state. Caller holds the lock."""
        TRANSITIONS.check(verb, self._state, DEVICE)

    def _transition(self, verb: str) -> None:
        self._check(verb)
        self._state = TRANSITIONS.after(verb, self._state)

    def _pulse_time_ns(self, index: int) -> int:
        assert self._config is not None  # RUNNING implies configured
        return self._t0_ns + round(index * 1e9 / self._config.rate_hz)

    def _fire_next(self) -> None:
        """Emit pulse ``self._emitted`` to every listener, then count it."""
        index = self._emitted
        # a camera's failure does not stop a TTL line: Listeners records and logs it
        self._listeners.emit(Pulse(index, self._pulse_time_ns(index)))
        with self._lock:
            self._emitted = index + 1
            if self._pulses_requested is not None and self._emitted >= self._pulses_requested:
                self._state = TriggerState.CONFIGURED
                self._done.notify_all()

    def _join_finished_thread(self) -> None:
        """Join the pulse thread of the last run (ended or ending); not from the thread itself."""
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()
            self._thread = None

    def _run_realtime(self, stop: threading.Event, ready: threading.Event) -> None:
        priority = realtime.PulseThreadPriority(f"{DEVICE} pulse thread")
        try:
            priority.start()
            self._t0_ns = self.clock.now_ns()
        finally:
            ready.set()
        try:
            self._pulse_loop(stop, priority)
        finally:
            priority.stop()

    def _pulse_loop(self, stop: threading.Event, priority: realtime.PulseThreadPriority) -> None:
        assert self._config is not None  # RUNNING implies configured
        spin_ns = min(self._spin_ns, round(0.25e9 / self._config.rate_hz))
        while self._state is TriggerState.RUNNING and not stop.is_set():
            deadline_ns = self._pulse_time_ns(self._emitted)
            remaining_ns = deadline_ns - time.monotonic_ns()
            if remaining_ns > spin_ns and stop.wait((remaining_ns - spin_ns) / 1e9):
                break
            priority.note(overdue=remaining_ns < 0)
            while time.monotonic_ns() < deadline_ns:
                pass  # the last stretch: a busy wait hits the deadline to a few µs
            lateness_ns = time.monotonic_ns() - deadline_ns
            if lateness_ns > self._max_lateness_ns:
                self._max_lateness_ns = lateness_ns
            self._fire_next()
        logger.debug("simulated trigger bus thread ends after %d pulses", self._emitted)
