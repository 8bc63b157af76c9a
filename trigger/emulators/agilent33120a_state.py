"""The state of an emulated 33120A and what its output looks like at a camera input."""

from __future__ import annotations

import dataclasses
import enum
import math

TTL_HIGH_V = 2.0  # an input reads high at or above this
TTL_LOW_V = 0.8  # and low at or below this
MIN_FREQUENCY_HZ = 100e-6
MAX_FREQUENCY_HZ = 15e6
MAX_BURST_CYCLES = 50_000
MAX_SLOW_BURST_S = 500.0  # below 100 Hz a burst lasts at most this long
SLOW_BURST_BELOW_HZ = 100.0
HIGH_Z_LOAD = 9.9e37  # what OUTP:LOAD? answers for INF


class Shape(enum.Enum):
    SIN = "SIN"
    SQU = "SQU"
    TRI = "TRI"
    RAMP = "RAMP"
    NOIS = "NOIS"
    DC = "DC"
    USER = "USER"


PERIODIC = {Shape.SIN, Shape.SQU, Shape.TRI, Shape.RAMP}
SHAPE_NAMES = {shape.value: shape for shape in Shape} | {
    "SINUSOID": Shape.SIN,
    "SQUARE": Shape.SQU,
    "TRIANGLE": Shape.TRI,
    "NOISE": Shape.NOIS,
}


@dataclasses.dataclass
class WaveformState:
    """What ``*RST`` sets: 1 kHz sine, 100 mVpp into 50 Ω, burst off, immediate trigger."""

    shape: Shape = Shape.SIN
    frequency_hz: float = 1000.0
    amplitude_vpp: float = 0.1  # as programmed, i.e. at the selected termination
    offset_v: float = 0.0
    high_z_load: bool = False
    duty_cycle_pct: float = 50.0
    burst_enabled: bool = False
    burst_source: str = "INT"
    burst_cycles: int = 1
    burst_phase_deg: float = 0.0
    burst_rate_hz: float = 100.0
    trigger_source: str = "IMM"

    @property
    def input_gain(self) -> float:
        """Programmed volts → volts at a high-impedance input (double for a 50 Ω setting)."""
        return 1.0 if self.high_z_load else 2.0

    @property
    def max_v(self) -> float:
        """Largest |offset| + Vpp/2 at the selected termination (10 V open circuit)."""
        return 10.0 if self.high_z_load else 5.0

    @property
    def amplitude_range(self) -> tuple[float, float]:
        return (0.1, 20.0) if self.high_z_load else (0.05, 10.0)

    @property
    def levels_at_input(self) -> tuple[float, float]:
        """(high, low) volts at a high-impedance input."""
        if self.shape is Shape.DC:
            level = self.offset_v * self.input_gain
            return level, level
        half = self.amplitude_vpp / 2
        return (self.offset_v + half) * self.input_gain, (self.offset_v - half) * self.input_gain

    @property
    def triggers_cameras(self) -> bool:
        """Whether the waveform crosses both TTL thresholds once a period."""
        high, low = self.levels_at_input
        return self.shape in PERIODIC and high >= TTL_HIGH_V and low <= TTL_LOW_V

    @property
    def waiting_for_trigger(self) -> bool:
        """A triggered burst, idle at its start phase until the trigger."""
        return self.burst_enabled and self.burst_source == "EXT" and self.trigger_source != "IMM"

    def level_at_phase(self, phase_deg: float) -> float:
        """Volts at a high-impedance input at ``phase_deg`` (square: high over [0°, duty·360°))."""
        high, low = self.levels_at_input
        if self.shape is Shape.SQU:
            return high if phase_deg % 360.0 < self.duty_cycle_pct * 3.6 else low
        return (high + low) / 2 + (high - low) / 2 * math.sin(math.radians(phase_deg))

    def line_high(self, previous: bool) -> bool:
        """The logic level a camera input reads while nothing pulses (``previous`` between
        the thresholds: TTL inputs have hysteresis)."""
        if self.shape in PERIODIC and self.waiting_for_trigger:
            highest = lowest = self.level_at_phase(self.burst_phase_deg)
        else:
            highest, lowest = self.levels_at_input
        if highest >= TTL_HIGH_V:
            return True
        if lowest <= TTL_LOW_V:
            return False
        return previous

    @property
    def first_edge_offset_s(self) -> float:
        """From a burst's start (at its start phase) to its first rising edge (at 360°)."""
        return (360.0 - self.burst_phase_deg) % 360.0 / 360.0 / self.frequency_hz

    @property
    def burst_too_long(self) -> bool:
        """Below 100 Hz the 33120A bursts for at most 500 s."""
        return (
            self.frequency_hz < SLOW_BURST_BELOW_HZ
            and self.burst_cycles / self.frequency_hz > MAX_SLOW_BURST_S
        )


@dataclasses.dataclass(frozen=True)
class OutputSnapshot:
    """The output as a high-impedance camera input sees it."""

    shape: Shape
    frequency_hz: float
    high_v: float
    low_v: float
    duty_cycle_pct: float
    high_z_load: bool
    burst_enabled: bool
    burst_cycles: int
    pulsing: bool
