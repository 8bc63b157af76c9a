"""The output line of an emulated 33120A: when camera inputs see rising edges.

Given the instrument's settings after each command, ``OutputLine`` runs the matching
pulse schedule on a ``PulseTrain`` (continuous wave, internal bursts, or one triggered
burst), and tracks the static logic level in between: a level lifted through the TTL
threshold while nothing pulses (e.g. raising the offset of an idle burst whose start
phase is high) is a stray edge, and every camera would take a frame on it.
"""

from __future__ import annotations

import logging
import threading
import time

from trigger.emulators.agilent33120a_state import WaveformState
from trigger.emulators.pulse_train import PulseTrain, periodic_deadlines, repeating_bursts
from trigger.observe import Pulse

log = logging.getLogger(__name__)

_BURST = ("burst",)


class OutputLine:
    """Pulses and the static level, kept in line with the settings; call ``update`` after
    every command (under the instrument's lock)."""

    def __init__(self) -> None:
        self._count_lock = threading.Lock()
        self._rising_edges = 0
        self.pulses = PulseTrain(name="33120A emulator pulses")
        self.pulses.subscribe(self._count_edge)
        self._run_key: tuple[object, ...] | None = None
        self._line_high = False  # the logic level at a camera input while nothing pulses

    @property
    def rising_edges(self) -> int:
        """Every rising edge since the line was created, stray ones included."""
        with self._count_lock:
            return self._rising_edges

    def fire_burst(self, state: WaveformState) -> None:
        """``*TRG`` on an armed triggered burst; ignored mid-burst, and below TTL."""
        if (self._run_key == _BURST and self.pulses.running) or not state.triggers_cameras:
            return
        start_ns = time.monotonic_ns()
        period_s = 1.0 / state.frequency_hz
        self.pulses.run(
            periodic_deadlines(start_ns, period_s, state.burst_cycles, state.first_edge_offset_s)
        )
        self._run_key = _BURST

    def update(self, state: WaveformState) -> None:
        """Bring the pulse thread in line with ``state``."""
        if not state.triggers_cameras:
            key: tuple[object, ...] | None = None
        elif not state.burst_enabled or (
            state.burst_source == "EXT" and state.trigger_source == "IMM"
        ):
            key = ("continuous", state.frequency_hz)
        elif state.burst_source == "INT":
            key = (
                "internal",
                state.frequency_hz,
                state.burst_cycles,
                state.burst_rate_hz,
                state.burst_phase_deg,
            )
        else:  # a triggered burst: running after *TRG, else idle at its start phase
            key = _BURST if self._run_key == _BURST and self.pulses.running else None
        if key == self._run_key and (key is None or self.pulses.running):
            if key is None:
                self._settle(state)
            return
        self._run_key = key
        if key is None:
            self.pulses.halt()
            self._settle(state)
            return
        self._line_high = False  # where a stopped wave leaves the line is unknown: assume low
        start_ns = time.monotonic_ns()
        if key[0] == "continuous":
            self.pulses.run(periodic_deadlines(start_ns, 1.0 / state.frequency_hz))
        else:
            self.pulses.run(
                repeating_bursts(
                    start_ns,
                    1.0 / state.frequency_hz,
                    state.burst_cycles,
                    state.first_edge_offset_s,
                    1.0 / state.burst_rate_hz,
                )
            )

    def close(self) -> None:
        self.pulses.close()

    def _settle(self, state: WaveformState) -> None:
        high = state.line_high(self._line_high)
        if high and not self._line_high:
            log.info("33120A emulator: stray rising edge at the camera inputs")
            self.pulses.run(iter([time.monotonic_ns()]), keep_record=True)
        self._line_high = high

    def _count_edge(self, pulse: Pulse) -> None:
        del pulse  # every pulse is one rising edge
        with self._count_lock:
            self._rising_edges += 1
