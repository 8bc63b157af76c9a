"""The checks a session's start must pass, each refusing with the operator's reason.

The request itself (its name, a duration or a pulse count), the controller's state (no
session running, a new name, every host connected), and the hosts' replies along the
start: every host answered, every pre-flight check passed, every camera armed. Each
raises :class:`~global_server.protocol.control.CommandFailed` naming what failed.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence
from typing import Any

from acquisition.rig_model import RigFile
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed
from global_server.session_record import SESSION_NAME, SessionRecord


def check_start_request(request: m.SessionStart) -> None:
    """Refuse a start whose name, duration or pulse count is not one a session can have."""
    if not SESSION_NAME.match(request.name):
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"session name {request.name!r}: expected 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit",
        )
    if request.duration_s is not None and request.pulses is not None:
        raise CommandFailed(
            m.ErrorCode.FAILED, "give a session a duration or a pulse count, not both"
        )
    for key, value in (("duration_s", request.duration_s), ("pulses", request.pulses)):
        if value is not None and not value > 0:
            raise CommandFailed(m.ErrorCode.FAILED, f"session {key} must be > 0, got {value!r}")


def check_can_start(
    current: SessionRecord | None,
    request: m.SessionStart,
    state_dir: pathlib.Path,
    missing: Sequence[str],
    rig: RigFile,
) -> None:
    """No session is running, the name is new under ``state_dir``, no host is ``missing``."""
    if current is not None and not current.machine.state.final:
        raise CommandFailed(
            m.ErrorCode.ILLEGAL_STATE,
            f"session {current.machine.name} is {current.machine.state.value}: stop it before starting another",
        )
    if (state_dir / request.name).exists():
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"session {request.name!r} exists already; choose another name",
        )
    if missing:
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"cannot start {request.name}: host(s) {', '.join(missing)} not connected "
            f"({len(rig.hosts) - len(missing)} of {len(rig.hosts)} registered)",
        )


def expect_replies(replies: dict[str, Any], verb: str) -> dict[str, Any]:
    """``replies`` if no host failed ``verb``; else the failures, every host named."""
    failed = [f"{h}: {r}" for h, r in replies.items() if isinstance(r, CommandFailed)]
    if failed:
        raise CommandFailed(
            m.ErrorCode.FAILED, f"{verb} failed on {len(failed)} host(s): {'; '.join(failed)}"
        )
    return replies


def check_preflight(reports: dict[str, Any]) -> None:
    """Every check of every host's pre-flight report passed."""
    failures = [
        f"{host} {c.camera + ' ' if c.camera else ''}{c.name}: {c.detail}" + (f" ({c.fix})" if c.fix else "")
        for host, r in reports.items() if isinstance(r, m.PreflightReport)
        for c in r.checks if not c.passed
    ]  # fmt: skip
    if failures:
        raise CommandFailed(m.ErrorCode.FAILED, f"pre-flight failed: {'; '.join(failures)}")


def check_armed(rig: RigFile, armed: dict[str, Any]) -> None:
    """Every host armed every camera the rig gives it."""
    for host, reply in armed.items():
        want = {c.name for c in rig.cameras_on(host)}
        got = set(reply.cameras) if isinstance(reply, m.Armed) else set()
        if want - got:
            raise CommandFailed(
                m.ErrorCode.FAILED,
                f"host {host} did not arm {', '.join(sorted(want - got))}",
            )
