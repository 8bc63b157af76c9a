"""Explicit state machines for the trigger generators: which verb is legal in which state.

Every generator (the simulated bus, the 33120A, the trigger box) keeps a table of
``verb -> (states it may be called from, the state it leads to)`` and asks it before
acting, so an illegal call is one error that names the verb, the state and what would
have been legal, instead of a device error or a silent no-op.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from trigger.protocol import TriggerError, TriggerState


@dataclass(frozen=True)
class Transition:
    allowed: frozenset[TriggerState]
    target: TriggerState | None  # None: the verb does not change the state by itself
    hint: str = ""  # what to do first, for the error ("arm first")


class TransitionTable:
    def __init__(self, transitions: Mapping[str, Transition]) -> None:
        self._transitions = dict(transitions)

    def check(self, verb: str, state: TriggerState, device: str) -> None:
        """Raise TriggerError unless ``verb`` is legal in ``state``; ``device`` opens the message."""
        transition = self._transitions[verb]
        if state not in transition.allowed:
            legal = ", ".join(sorted(s.value for s in transition.allowed))
            hint = transition.hint or ("configure first" if state is TriggerState.IDLE else "")
            hint = f" ({hint})" if hint else ""
            raise TriggerError(
                f"{device}: cannot {verb} in state {state.value!r}{hint}; {verb} is legal in: {legal}"
            )

    def after(self, verb: str, state: TriggerState) -> TriggerState:
        """The state ``verb`` leads to from ``state`` (checked beforehand)."""
        target = self._transitions[verb].target
        return state if target is None else target

    def verbs(self) -> tuple[str, ...]:
        return tuple(self._transitions)
