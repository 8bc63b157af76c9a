"""The session state machine: the happy path, every illegal command, failure and abort."""

from __future__ import annotations

import pytest

from global_server.session_state import (
    TRANSITIONS,
    IllegalTransition,
    SessionCommand,
    SessionState,
    SessionStateMachine,
)


def test_the_happy_path_and_its_snapshot():
    m = SessionStateMachine("s1")
    for at, command in enumerate(["configure", "preflight", "arm", "start", "stop", "finalize"]):
        m.apply(command, at_ns=at)
    snap = m.snapshot()
    assert snap.state is SessionState.FINALIZED and snap.since_ns == 5 and snap.allowed == ()
    assert [t.state.value for t in snap.history] == [
        "configured", "preflight", "armed", "recording", "draining", "finalized",
    ]  # fmt: skip


def test_every_state_has_a_row_and_final_states_allow_nothing():
    assert set(TRANSITIONS) == set(SessionState)
    for state in SessionState:
        assert (TRANSITIONS[state] == {}) == state.final
        if not state.final:
            assert TRANSITIONS[state][SessionCommand.FAIL] is SessionState.FAILED
            assert TRANSITIONS[state][SessionCommand.ABORT] is SessionState.ABORTED


def test_illegal_command_names_the_state_the_command_and_what_is_allowed():
    m = SessionStateMachine("s1", "recording")
    with pytest.raises(
        IllegalTransition,
        match=r"^session 's1' is recording: cannot arm \(allowed: stop, fail, abort\)$",
    ):
        m.apply("arm")
    assert m.state is SessionState.RECORDING and not m.can("start") and m.can(SessionCommand.STOP)


def test_a_failure_records_why_and_ends_the_session():
    m = SessionStateMachine("s1")
    m.apply("configure")
    m.apply("preflight")
    m.apply("fail", at_ns=7, reason="local2 cam_4: socket receive buffer 212992 < 8 MiB")
    snap = m.snapshot()
    assert snap.state is SessionState.FAILED and snap.reason.startswith("local2 cam_4")
    with pytest.raises(
        IllegalTransition,
        match=r"^session 's1' is failed: cannot configure \(allowed: nothing: the session is over\)$",
    ):
        m.apply("configure")


def test_bad_commands_states_and_names_are_named():
    with pytest.raises(
        ValueError,
        match=r"^unknown session command 'begin' \(expected one of configure, .*abort\)$",
    ):
        SessionStateMachine("s1").apply("begin")
    with pytest.raises(
        ValueError, match=r"^unknown session state 'running' \(expected one of idle, .*aborted\)$"
    ):
        SessionStateMachine("s1", "running")
    with pytest.raises(ValueError, match=r"^session name must be a non-empty string, got ' '$"):
        SessionStateMachine(" ")
