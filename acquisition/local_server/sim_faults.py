"""The faults a simulated local server injects (``--inject KIND:CAMERA:INDEX``).

Each acts on one camera at one trigger index, as on a real rig: ``drop`` (exposed, lost
in transport: the frame id advances), ``miss`` (the camera missed the pulse: the frame id
does not advance), ``late`` (reaches its host after the index is final), ``drift`` (its
clock runs ``index`` ppm fast), ``preflight`` (its camera check fails).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class FaultKind(enum.Enum):
    DROP = "drop"
    MISS = "miss"
    LATE = "late"
    DRIFT = "drift"
    PREFLIGHT = "preflight"


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    camera: str
    index: int  # the trigger index; ppm for drift; ignored for preflight

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND:CAMERA:INDEX`` as ``--inject`` takes it."""
        parts = text.split(":")
        kinds = ", ".join(k.value for k in FaultKind)
        if len(parts) != 3 or not parts[1]:
            raise ValueError(
                f"--inject {text!r}: expected KIND:CAMERA:INDEX with KIND one of {kinds}"
            )
        try:
            kind = FaultKind(parts[0])
        except ValueError:
            raise ValueError(
                f"--inject {text!r}: unknown fault kind {parts[0]!r} (expected one of {kinds})"
            ) from None
        try:
            index = int(parts[2])
        except ValueError:
            raise ValueError(
                f"--inject {text!r}: INDEX must be an integer, got {parts[2]!r}"
            ) from None
        if index < 0:
            raise ValueError(f"--inject {text!r}: INDEX must be >= 0, got {index}")
        return cls(kind, parts[1], index)

    def text(self) -> str:
        return f"{self.kind.value}:{self.camera}:{self.index}"
