"""The demo's child processes: one process group, stopped together on exit and on Ctrl-C.

Every process ``oms demo`` starts joins one process group (the first child leads it), so
that one ``killpg`` reaches them all, and each asks the kernel for SIGTERM should the demo
itself die without cleaning up (``PR_SET_PDEATHSIG``), so that not even ``kill -9`` of the
demo leaves a studio running. Their output goes to one log file each.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import pathlib
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
STOP_WAIT_S = 15.0  # a local server drains its session on SIGTERM


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError, AttributeError):  # not Linux: the process group still reaches it
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: pathlib.Path

    def log_tail(self, lines: int = 8) -> str:
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


class ProcessGroup:
    """Start ``oms`` subcommands (or modules) as children in one process group."""

    def __init__(self, log_dir: pathlib.Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []
        self.pgid: int | None = None
        root = pathlib.Path(__file__).resolve().parents[1]
        path = os.environ.get("PYTHONPATH")
        # the demo's studio is unauthenticated: an operator's $OMS_KEYS is not its keys
        self.env = {k: v for k, v in os.environ.items() if k != "OMS_KEYS"}
        self.env["PYTHONPATH"] = f"{root}{os.pathsep}{path}" if path else str(root)

    def start(self, name: str, *oms_args: str) -> Child:
        """``python -m global_server.cli ARGS`` (an ``oms`` subcommand) as child ``name``."""
        return self.spawn(name, [sys.executable, "-m", "global_server.cli", *oms_args])

    def spawn(self, name: str, argv: list[str]) -> Child:
        """``argv`` as child ``name`` in the group, its output in ``LOG_DIR/NAME.log``."""
        log_path = self.log_dir / f"{name}.log"
        with open(log_path, "wb") as out:
            process = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=self.env,
                process_group=0 if self.pgid is None else self.pgid,
                preexec_fn=_die_with_parent,
            )
        if self.pgid is None:
            self.pgid = process.pid
        child = Child(name, process, log_path)
        self.children.append(child)
        return child

    def check_alive(self) -> None:
        """Raise naming the first child that has exited, with the end of its log."""
        for child in self.children:
            code = child.process.poll()
            if code is not None:
                raise ChildExited(child, code)

    def stop(self) -> list[str]:
        """SIGTERM to the group, wait, SIGKILL what is left; the names of children killed."""
        if self.pgid is None:
            return []
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.pgid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_WAIT_S
        killed = []
        for child in self.children:
            try:
                child.process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()
                killed.append(child.name)
        with contextlib.suppress(ProcessLookupError):  # anything a child started in the group
            os.killpg(self.pgid, signal.SIGKILL)
        if killed:
            log.warning("killed %s: no exit within %.0f s of SIGTERM", ", ".join(killed), STOP_WAIT_S)
        return killed


class ChildExited(RuntimeError):
    def __init__(self, child: Child, code: int) -> None:
        tail = child.log_tail()
        super().__init__(
            f"{child.name} exited with status {code} (log {child.log_path})" + (f":\n{tail}" if tail else "")
        )
        self.child = child
