"""Faults a simulated camera can be told to suffer: by schedule, or by seeded chance.

A ``FaultPlan`` answers, for one exposure of one camera, which faults strike it. The
exposure is named by its index: the trigger pulse index in triggered mode, the count
of exposures since ``start`` in free-run. Chance is a counter-based hash of
(seed, camera, exposure, kind), so the same seed gives the same faults whatever the
timing, order or number of calls.

What each fault does (and how it shows in the delivered frames):

- ``LOST_IN_TRANSPORT``: exposed, the frame counter advances, the frame never arrives
  (the next delivered frame id skips one).
- ``MISSED_PULSE``: the camera does not expose: its counter does not advance and the
  next device-timestamp gap is two periods.
- ``LATE_DELIVERY``: the host receive time is ``duration_ms`` later; order is kept,
  so frames behind it wait too.
- ``DUPLICATE_DELIVERY``: the same frame (id, timestamp, pixels) arrives twice.
- ``STALL``: delivery stops for ``duration_ms``, then the backlog arrives at once;
  frames that find no free host buffer are lost (frame ids skip).
- ``INCOMPLETE``: packets went missing: delivered in order with status INCOMPLETE
  and the second half of the rows zero (the payload that never came).
- ``DISCONNECT``: the device drops off at that pulse: fetch raises DeviceLost; it is
  absent from discovery for ``duration_ms``, then can be reopened (counter reset).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType


class FaultKind(enum.Enum):
    LOST_IN_TRANSPORT = "lost_in_transport"
    MISSED_PULSE = "missed_pulse"
    LATE_DELIVERY = "late_delivery"
    DUPLICATE_DELIVERY = "duplicate_delivery"
    STALL = "stall"
    INCOMPLETE = "incomplete"
    DISCONNECT = "disconnect"


# Kinds whose effect lasts a while need a duration; the others take none.
_NEEDS_DURATION = frozenset({FaultKind.LATE_DELIVERY, FaultKind.STALL})
_TAKES_DURATION = _NEEDS_DURATION | {FaultKind.DISCONNECT}

DEFAULT_DURATIONS_MS: Mapping[FaultKind, float] = MappingProxyType(
    {FaultKind.LATE_DELIVERY: 50.0, FaultKind.STALL: 250.0, FaultKind.DISCONNECT: 0.0}
)


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    duration_ms: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.kind, FaultKind):
            raise ValueError(f"fault kind must be a FaultKind, got {self.kind!r}")
        if self.kind in _NEEDS_DURATION and not self.duration_ms > 0:
            raise ValueError(
                f"fault {self.kind.value} needs duration_ms > 0, got {self.duration_ms!r}"
            )
        if self.kind in _TAKES_DURATION and self.duration_ms < 0:
            raise ValueError(
                f"fault {self.kind.value} needs duration_ms >= 0, got {self.duration_ms!r}"
            )
        if self.kind not in _TAKES_DURATION and self.duration_ms != 0:
            raise ValueError(
                f"fault {self.kind.value} takes no duration_ms, got {self.duration_ms!r}"
            )


_MASK64 = (1 << 64) - 1
_KIND_NUMBER = {kind: number for number, kind in enumerate(FaultKind)}


def _splitmix64(x: int) -> int:
    """One round of SplitMix64: a fast, well-mixed 64-bit hash of an integer."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def uniform_draw(seed: int, stream: int, index: int, kind: FaultKind) -> float:
    """A uniform number in [0, 1) fixed by (seed, stream, index, kind)."""
    h = _splitmix64(seed & _MASK64)
    for part in (stream, index, _KIND_NUMBER[kind]):
        h = _splitmix64(h ^ (part & _MASK64))
    return (h >> 11) / float(1 << 53)


@dataclass(frozen=True)
class FaultPlan:
    """Which faults strike which exposures of one camera.

    ``schedule`` maps an exposure index to one fault or several; ``probabilities``
    gives each kind a chance per exposure (drawn faults last ``durations_ms[kind]``,
    defaulting to ``DEFAULT_DURATIONS_MS``).
    """

    schedule: Mapping[int, Fault | Sequence[Fault]] = field(default_factory=dict)
    probabilities: Mapping[FaultKind, float] = field(default_factory=dict)
    seed: int = 0
    durations_ms: Mapping[FaultKind, float] = field(default_factory=dict)
    _drawn: tuple[Fault, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        schedule: dict[int, tuple[Fault, ...]] = {}
        for index, faults in self.schedule.items():
            if not isinstance(index, int) or isinstance(index, bool) or index < 0:
                raise ValueError(f"fault schedule index must be an integer >= 0, got {index!r}")
            listed = (faults,) if isinstance(faults, Fault) else faults
            if not isinstance(listed, list | tuple) or not all(
                isinstance(f, Fault) for f in listed
            ):
                raise ValueError(
                    f"fault schedule at {index} must be a Fault or a list of Faults, got {faults!r}"
                )
            schedule[index] = tuple(listed)
        for kind, p in self.probabilities.items():
            if not isinstance(kind, FaultKind):
                raise ValueError(f"fault probability key must be a FaultKind, got {kind!r}")
            if not 0.0 <= p <= 1.0:
                raise ValueError(
                    f"fault probability of {kind.value} must be within [0, 1], got {p!r}"
                )
        durations = dict(DEFAULT_DURATIONS_MS)
        durations.update(self.durations_ms)
        drawn = tuple(
            Fault(kind, durations.get(kind, 0.0)) for kind, p in self.probabilities.items() if p > 0
        )  # validates the durations of drawn kinds
        object.__setattr__(self, "schedule", MappingProxyType(schedule))
        object.__setattr__(self, "probabilities", MappingProxyType(dict(self.probabilities)))
        object.__setattr__(self, "durations_ms", MappingProxyType(durations))
        object.__setattr__(self, "_drawn", drawn)

    @property
    def empty(self) -> bool:
        return not self.schedule and not self._drawn

    def faults_at(self, exposure_index: int, stream: int = 0) -> tuple[Fault, ...]:
        """The faults striking exposure ``exposure_index`` of camera ``stream`` (often none)."""
        scheduled = self.schedule.get(exposure_index, ())
        if not self._drawn:
            return scheduled
        drawn = tuple(
            fault
            for fault in self._drawn
            if uniform_draw(self.seed, stream, exposure_index, fault.kind)
            < self.probabilities[fault.kind]
        )
        return scheduled + drawn


NO_FAULTS = FaultPlan()


def fault_of(faults: tuple[Fault, ...], kind: FaultKind) -> Fault | None:
    """The first fault of ``kind`` among ``faults``, or None."""
    for fault in faults:
        if fault.kind is kind:
            return fault
    return None
