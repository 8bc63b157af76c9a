"""The lifecycle of an opened camera, as an explicit state machine.

OPEN → CONFIGURED → STREAMING ⇄ CONFIGURED; LOST once the device vanished (only stop
and close remain legal); CLOSED at the end (close is idempotent). Every backend keeps
one ``Lifecycle`` and asks it before acting, so an illegal call is one clear error.
"""

from __future__ import annotations

import enum

from acquisition.cameras.protocol import CameraError


class CameraState(enum.Enum):
    OPEN = "open"
    CONFIGURED = "configured"
    STREAMING = "streaming"
    LOST = "lost"
    CLOSED = "closed"


class CameraStateError(CameraError):
    """A verb called in a state that does not allow it (fetch before start, ...)."""


# which states each verb may be called from, and the state it leads to
TRANSITIONS: dict[str, tuple[frozenset[CameraState], CameraState | None]] = {
    "configure": (frozenset({CameraState.OPEN, CameraState.CONFIGURED}), CameraState.CONFIGURED),
    "start": (frozenset({CameraState.CONFIGURED}), CameraState.STREAMING),
    "stop": (frozenset({CameraState.STREAMING, CameraState.LOST, CameraState.CONFIGURED}), None),
    "fetch": (frozenset({CameraState.STREAMING}), None),
    "preflight": (frozenset({CameraState.CONFIGURED, CameraState.STREAMING}), None),
}


class Lifecycle:
    def __init__(self, camera_id: str) -> None:
        self.camera_id = camera_id
        self.state = CameraState.OPEN

    def check(self, verb: str) -> None:
        """Raise CameraStateError unless ``verb`` is legal now."""
        allowed, _ = TRANSITIONS[verb]
        if self.state not in allowed:
            names = ", ".join(sorted(s.value for s in allowed))
            raise CameraStateError(
                f"camera {self.camera_id}: cannot {verb} while {self.state.value} (only while {names})"
            )

    def advance(self, verb: str) -> None:
        """Record that ``verb`` succeeded (call after ``check`` and the action)."""
        _, target = TRANSITIONS[verb]
        if target is not None:
            self.state = target
        elif verb == "stop" and self.state is CameraState.STREAMING:
            self.state = CameraState.CONFIGURED

    def lost(self) -> None:
        if self.state is not CameraState.CLOSED:
            self.state = CameraState.LOST

    def close(self) -> bool:
        """Mark closed; False when it already was (close twice is harmless)."""
        if self.state is CameraState.CLOSED:
            return False
        self.state = CameraState.CLOSED
        return True
