"""The session's lifecycle as an explicit state machine (a transition table, no ifs).

    idle ─configure→ configured ─preflight→ preflight ─arm→ armed ─start→ recording
    recording ─stop→ draining ─finalize→ finalized

``configure`` may be repeated while configured (a changed rig or setting), and
``preflight`` re-run from ``preflight`` or after a re-configure. ``fail`` (something
broke: a pre-flight check, a host, the trigger) and ``abort`` (the operator) end any
state that is not final. ``finalized``, ``failed`` and ``aborted`` are final: a new
session starts a new machine. An illegal command raises :class:`IllegalTransition`
naming the session, its state, the command and what the state allows.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from types import MappingProxyType


class SessionState(enum.Enum):
    IDLE = "idle"
    CONFIGURED = "configured"  # every local server has the rig, calibration and settings
    PREFLIGHT = "preflight"  # checks running on every host
    ARMED = "armed"  # every camera armed; the trigger is not yet pulsing
    RECORDING = "recording"
    DRAINING = "draining"  # trigger stopped; waiting for every camera's last frame
    FINALIZED = "finalized"  # manifest written
    FAILED = "failed"
    ABORTED = "aborted"

    @property
    def final(self) -> bool:
        return self in (SessionState.FINALIZED, SessionState.FAILED, SessionState.ABORTED)


class SessionCommand(enum.Enum):
    CONFIGURE = "configure"
    PREFLIGHT = "preflight"
    ARM = "arm"
    START = "start"
    STOP = "stop"
    FINALIZE = "finalize"
    FAIL = "fail"
    ABORT = "abort"


S, C = SessionState, SessionCommand
_ENDINGS = {C.FAIL: S.FAILED, C.ABORT: S.ABORTED}
TRANSITIONS: MappingProxyType[SessionState, MappingProxyType[SessionCommand, SessionState]] = (
    MappingProxyType(
        {
            state: MappingProxyType(table)
            for state, table in {
                S.IDLE: {C.CONFIGURE: S.CONFIGURED, **_ENDINGS},
                S.CONFIGURED: {C.CONFIGURE: S.CONFIGURED, C.PREFLIGHT: S.PREFLIGHT, **_ENDINGS},
                S.PREFLIGHT: {
                    C.CONFIGURE: S.CONFIGURED,
                    C.PREFLIGHT: S.PREFLIGHT,
                    C.ARM: S.ARMED,
                    **_ENDINGS,
                },
                S.ARMED: {C.START: S.RECORDING, C.STOP: S.DRAINING, **_ENDINGS},
                S.RECORDING: {C.STOP: S.DRAINING, **_ENDINGS},
                S.DRAINING: {C.FINALIZE: S.FINALIZED, **_ENDINGS},
                S.FINALIZED: {},
                S.FAILED: {},
                S.ABORTED: {},
            }.items()
        }
    )
)
del S, C


class IllegalTransition(Exception):
    """A command the session's current state does not allow."""


@dataclass(frozen=True)
class Transition:
    previous: SessionState
    command: SessionCommand
    state: SessionState
    at_ns: int | None
    reason: str


@dataclass(frozen=True)
class SessionSnapshot:
    name: str
    state: SessionState
    since_ns: int | None  # when it entered the state (the caller's clock)
    allowed: tuple[SessionCommand, ...]
    history: tuple[Transition, ...]  # the newest ``history`` transitions
    reason: str  # why it is in this state (the failure, for failed and aborted)


def parse_command(value: SessionCommand | str) -> SessionCommand:
    if isinstance(value, SessionCommand):
        return value
    for command in SessionCommand:
        if command.value == value:
            return command
    allowed = ", ".join(c.value for c in SessionCommand)
    raise ValueError(f"unknown session command {value!r} (expected one of {allowed})")


def parse_state(value: SessionState | str) -> SessionState:
    if isinstance(value, SessionState):
        return value
    for state in SessionState:
        if state.value == value:
            return state
    allowed = ", ".join(s.value for s in SessionState)
    raise ValueError(f"unknown session state {value!r} (expected one of {allowed})")


class SessionStateMachine:
    def __init__(
        self,
        name: str,
        state: SessionState | str = SessionState.IDLE,
        *,
        since_ns: int | None = None,
        history: int = 64,
    ) -> None:
        """``state`` other than idle rebuilds a session after a global-server restart."""
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"session name must be a non-empty string, got {name!r}")
        self.name = name
        self._state = parse_state(state)
        self._since_ns = since_ns
        self._reason = ""
        self._history: deque[Transition] = deque(maxlen=history)

    @property
    def state(self) -> SessionState:
        return self._state

    def allowed(self) -> tuple[SessionCommand, ...]:
        return tuple(TRANSITIONS[self._state])

    def can(self, command: SessionCommand | str) -> bool:
        return parse_command(command) in TRANSITIONS[self._state]

    def apply(
        self, command: SessionCommand | str, *, at_ns: int | None = None, reason: str = ""
    ) -> SessionState:
        """Move by ``command``; raises :class:`IllegalTransition` where the state forbids it."""
        command = parse_command(command)
        table = TRANSITIONS[self._state]
        if command not in table:
            allowed = ", ".join(c.value for c in table) or "nothing: the session is over"
            raise IllegalTransition(
                f"session {self.name!r} is {self._state.value}: cannot {command.value} (allowed: {allowed})"
            )
        previous, self._state = self._state, table[command]
        self._since_ns = at_ns
        self._reason = reason
        self._history.append(Transition(previous, command, self._state, at_ns, reason))
        return self._state

    def snapshot(self) -> SessionSnapshot:
        return SessionSnapshot(
            self.name,
            self._state,
            self._since_ns,
            self.allowed(),
            tuple(self._history),
            self._reason,
        )
