"""The trigger-generator contract: one TTL pulse train opens every shutter.

A started generator keeps pulsing on its own until ``stop``; a failure while
configuring or starting always leaves the output stopped. ``arm`` prepares a start
without pulsing, so that the session controller can start pulses only after every
camera has confirmed it is armed (no fixed sleeps: handshakes).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable


class TriggerState(enum.Enum):
    CLOSED = "closed"
    IDLE = "idle"  # connected, output off
    CONFIGURED = "configured"  # rate and levels written, output off
    ARMED = "armed"  # ready: the next start pulses at once
    RUNNING = "running"
    FAULT = "fault"  # output forced off after an error


@dataclass(frozen=True)
class TriggerConfig:
    """Pulse train settings; units in the names."""

    rate_hz: float = 30.0
    duty_cycle: float = 0.5  # fraction of the period the output is high
    high_v: float = 5.0  # at a high-impedance camera input
    low_v: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"trigger rate_hz must be > 0, got {self.rate_hz!r}")
        if not 0.0 < self.duty_cycle < 1.0:
            raise ValueError(f"trigger duty_cycle must be within (0, 1), got {self.duty_cycle!r}")
        if not self.high_v > self.low_v:
            raise ValueError(
                f"trigger high_v must be above low_v, got high_v={self.high_v!r}, low_v={self.low_v!r}"
            )

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class TriggerStatus:
    """A snapshot of the generator."""

    state: TriggerState
    rate_hz: float | None
    pulses_requested: int | None  # None: free-running
    pulses_emitted: int | None  # None where the device cannot count
    counts_pulses: bool
    errors: tuple[str, ...] = ()
    detail: str = ""

    @property
    def running(self) -> bool:
        return self.state is TriggerState.RUNNING


class TriggerError(Exception):
    """Base of every trigger failure; the message names the port and what was expected."""


class TriggerTimeout(TriggerError):
    """The device did not answer in time."""


class TriggerProtocolError(TriggerError):
    """A reply that does not parse, or an acknowledgement that does not match."""


class WrongInstrument(TriggerError):
    """The device on the port identifies as something other than the one configured."""


class TriggerConfigurationError(TriggerError):
    """A setting the instrument refuses or cannot reach (e.g. a rate out of range)."""


@runtime_checkable
class TriggerGenerator(Protocol):
    def identify(self) -> str:
        """The instrument's identity string (checked against the configured kind)."""

    def configure(self, config: TriggerConfig) -> None: ...

    def arm(self) -> None:
        """Prepare to start; afterwards ``status().state`` is ARMED and nothing pulses yet."""

    def start(self, pulses: int | None = None) -> None:
        """Start pulsing: an exact burst of ``pulses``, or free-running when None."""

    def stop(self) -> None:
        """Stop the output; safe to call in any state, any number of times."""

    def status(self) -> TriggerStatus: ...

    def close(self) -> None:
        """Release the port; the output is left as it is (a started train keeps going)."""
