"""Gap records and sync alarms: what the local server writes and the global server reads.

A :class:`Gap` says that a camera has no frame for a run of trigger indices, and why:
the camera never exposed (``missed_pulse``: its frame counter did not advance), it
exposed but the frame never reached the host (``transport_loss``: the counter skipped),
both within one run (``mixed``), the camera was disconnected (``disconnected``), or no
delivered frame bounds the run, so nothing tells the two apart (``undelivered``: before
a camera's first frame or after its last). Both types are plain frozen records with
``to_dict``/``from_dict`` (str keys, ints, strs, None) so they travel as msgpack maps and
sit in the manifest's JSON as they are.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any


class GapKind(enum.Enum):
    MISSED_PULSE = "missed_pulse"  # no exposure: device counter did not advance
    TRANSPORT_LOSS = "transport_loss"  # exposed, never delivered: device counter skipped
    MIXED = "mixed"  # one run holds both; counts in pulses_missed / frames_lost
    DISCONNECTED = "disconnected"  # the camera was off the network (re-anchored after)
    UNDELIVERED = "undelivered"  # no frame on one side of the run: cause unknown


@dataclass(frozen=True, slots=True)
class Gap:
    """No frame of ``camera`` for trigger indices ``first_index..last_index`` (inclusive).

    Evidence: the filed frames either side (index and unwrapped device frame id, None
    where there is none), the device-timestamp step across the run (None without
    timestamps), how many of the run's frames were lost in transport and how many
    pulses the camera missed (they add up to the run's length), and ``basis``, the
    assigner's index basis on the later side (``timestamp``, ``frame_id``, ``anchor``).
    """

    camera: str
    kind: GapKind
    first_index: int
    last_index: int
    frames_lost: int
    pulses_missed: int
    before_index: int | None = None
    before_frame_id: int | None = None
    after_index: int | None = None
    after_frame_id: int | None = None
    device_dt_ns: int | None = None
    basis: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.kind, GapKind):
            raise ValueError(f"gap kind must be a GapKind, got {self.kind!r}")
        if not 0 <= self.first_index <= self.last_index:
            raise ValueError(
                f"gap of {self.camera!r} must have 0 <= first_index <= last_index, "
                f"got {self.first_index}..{self.last_index}"
            )

    @property
    def length(self) -> int:
        return self.last_index - self.first_index + 1

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["kind"] = self.kind.value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Gap:
        return cls(
            **{**_known(cls, data, "gap"), "kind": _enum(GapKind, data.get("kind"), "gap kind")}
        )


class AlarmKind(enum.Enum):
    MISSING_FRAME = "missing_frame"  # a camera has no frame for a finished trigger index
    SKEW = "skew"  # spread of clock-corrected exposure times above the threshold
    STALLED = "stalled"  # a camera delivered nothing for longer than the stall timeout
    COUNTER_AHEAD = "counter_ahead"  # device frame counter ahead of the pulse count
    COUNTER_BEHIND = "counter_behind"  # device frame counter behind the pulse count
    PULSE_COUNT = "pulse_count"  # the trigger box's count disagrees with the assignment
    INDEX_COLLISION = "index_collision"  # two different frames claim one trigger index
    OFF_GRID = "off_grid"  # a device timestamp falls between pulses
    CLOCK_JUMP = "clock_jump"  # timestamps left the clock fit: the camera was re-anchored
    ANCHOR_SHIFT = "anchor_shift"  # the anchor frame came late: the segment's frames were refiled
    MISSED_PULSE_INFERRED = "missed_pulse_inferred"  # no timestamps: receive times show a shift
    UNASSIGNABLE = "unassignable"  # a frame could not be given a trigger index


@dataclass(frozen=True, slots=True)
class SyncAlarm:
    """One alarm: what, which camera (None: the whole rig), where, the measured value and
    the threshold it crossed (same unit, named in ``message``)."""

    kind: AlarmKind
    camera: str | None
    trigger_index: int | None
    value: float
    threshold: float
    message: str

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["kind"] = self.kind.value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SyncAlarm:
        values = _known(cls, data, "alarm")
        return cls(**{**values, "kind": _enum(AlarmKind, data.get("kind"), "alarm kind")})


def _known(cls: type, data: Mapping[str, Any], what: str) -> dict[str, Any]:
    """The fields of ``cls`` found in ``data`` (unknown keys tolerated, as on the wire)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{what} record must be a map, got {type(data).__name__}")
    fields = cls.__dataclass_fields__  # type: ignore[attr-defined]
    for name, f in fields.items():
        if name not in data and f.default is dataclasses.MISSING:
            raise ValueError(f"{what} record lacks field {name!r}")
    out = {k: v for k, v in data.items() if k in fields}
    for name, value in out.items():
        expected = _FIELD_TYPES.get(name)
        if (
            expected is not None
            and value is not None
            and (isinstance(value, bool) or not isinstance(value, expected))
        ):
            raise ValueError(
                f"{what} field {name!r} must be {expected.__name__ if isinstance(expected, type) else 'a number'}, got {value!r}"
            )
    return out


# Wire types of the record fields (ints may be None where the field allows it).
_FIELD_TYPES: dict[str, type | tuple[type, ...]] = {
    "camera": str, "first_index": int, "last_index": int, "frames_lost": int, "pulses_missed": int,
    "before_index": int, "before_frame_id": int, "after_index": int, "after_frame_id": int,
    "device_dt_ns": int, "basis": str, "trigger_index": int, "value": (int, float),
    "threshold": (int, float), "message": str,
}  # fmt: skip


def _enum(kind: type[enum.Enum], value: object, what: str) -> Any:
    for member in kind:
        if member.value == value:
            return member
    allowed = ", ".join(repr(m.value) for m in kind)
    raise ValueError(f"{what} must be one of {allowed}, got {value!r}")
