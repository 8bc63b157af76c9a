"""What the 33120A can produce, checked before anything is written to it.

Square wave 100 µHz – 15 MHz; duty cycle 20–80 % (40–60 % above 5 MHz); 0.1–20 Vpp
within ±10 V at high impedance; a burst of 1–50,000 cycles that, below 100 Hz, lasts
at most 500 s. Each refusal names the port, the value and the range.
"""

from __future__ import annotations

import math

from trigger.protocol import TriggerConfig, TriggerConfigurationError

MIN_RATE_HZ = 100e-6  # square wave
MAX_RATE_HZ = 15e6
MAX_BURST_PULSES = 50_000
MAX_SLOW_BURST_S = 500.0
SLOW_BURST_BELOW_HZ = 100.0


def max_burst_pulses(rate_hz: float) -> int:
    """The longest exact burst the 33120A gives at ``rate_hz``: 50,000, and ≤ 500 s below 100 Hz."""
    if rate_hz < SLOW_BURST_BELOW_HZ:
        return min(MAX_BURST_PULSES, math.floor(MAX_SLOW_BURST_S * rate_hz + 1e-9))
    return MAX_BURST_PULSES


def check_config(config: TriggerConfig, port: str) -> None:
    """Refuse settings the 33120A cannot produce, naming the value and the range."""
    rate = config.rate_hz
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise TriggerConfigurationError(
            f"{port}: trigger rate {rate:g} Hz is outside the 33120A's square-wave range 100 µHz – 15 MHz"
        )
    duty_pct = config.duty_cycle * 100
    low, high = (40.0, 60.0) if rate > 5e6 else (20.0, 80.0)
    if not low - 1e-9 <= duty_pct <= high + 1e-9:
        raise TriggerConfigurationError(
            f"{port}: duty cycle {duty_pct:g} % is outside the 33120A's square-wave range {low:g}–{high:g} % at {rate:g} Hz"
        )
    amplitude = config.high_v - config.low_v
    if not 0.1 <= amplitude <= 20.0:
        raise TriggerConfigurationError(
            f"{port}: levels {config.low_v:g}–{config.high_v:g} V span {amplitude:g} V; the 33120A gives 0.1–20 Vpp at high impedance"
        )
    if max(abs(config.high_v), abs(config.low_v)) > 10.0:
        raise TriggerConfigurationError(
            f"{port}: levels {config.low_v:g}–{config.high_v:g} V reach beyond ±10 V, the 33120A's limit at high impedance"
        )


def check_burst(pulses: int, rate_hz: float, port: str) -> None:
    """Refuse a burst the 33120A cannot give exactly."""
    if isinstance(pulses, bool) or not isinstance(pulses, int) or pulses < 1:
        raise TriggerConfigurationError(
            f"{port}: the number of pulses must be a whole number ≥ 1 (leave it out to free-run), got {pulses!r}"
        )
    limit = max_burst_pulses(rate_hz)
    if pulses > limit:
        why = (
            f"below {SLOW_BURST_BELOW_HZ:g} Hz a burst lasts at most {MAX_SLOW_BURST_S:g} s"
            if limit < MAX_BURST_PULSES
            else f"a burst has at most {MAX_BURST_PULSES:,} cycles"
        )
        raise TriggerConfigurationError(
            f"{port}: a burst of {pulses:,} pulses at {rate_hz:g} Hz is beyond the 33120A ({why}: at most {limit:,} pulses at this rate); "
            "free-run instead (no pulse count) for longer sessions"
        )
