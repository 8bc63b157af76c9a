"""Real-time scheduling for the few threads that carry a pulse: best effort, never required.

A simulated TTL pulse is late by however long its thread waits for a CPU. On an idle host
that is tens of microseconds; with both cores busy an ordinary (``SCHED_OTHER``) thread
that wakes at its deadline waits behind the other runnable tasks for milliseconds (the
wire bench measured the sim bus's pulse thread up to 40 ms late). A ``SCHED_FIFO`` thread
preempts every ordinary task at once: the same wake-up measured 0.7 µs p99 at load 8.

So the pulse thread of a source (sim bus, emulator pulse train), the TTL wire's receiver
thread, and the ZeroMQ I/O threads of both wire ends ask for ``SCHED_FIFO`` at a low
real-time priority (:data:`PRIORITY`). These threads sleep nearly all the time and do a
few microseconds of work per pulse, so they cannot starve the host (and the kernel's RT
throttling keeps 5 % of each second for ordinary tasks regardless).

- Where the process may not (no ``CAP_SYS_NICE``, ``RLIMIT_RTPRIO`` below the priority,
  a cgroup without real-time budget, not Linux) the thread stays ordinary, its timer slack
  is cut to 1 ns (``prctl``) so at least its sleeps end on time, and one INFO line says so.
- ``OMS_REALTIME=0`` (or ``off``/``no``/``false``) turns the request off for the process.
- The policy is set with ``SCHED_RESET_ON_FORK``: a thread or process that a pulse
  listener starts is an ordinary one again.
- A real-time thread still needs the GIL at its deadline. A thread that wants the GIL
  waits up to the interpreter's switch interval (5 ms by default) before the holder is
  made to drop it, so one CPU-bound Python thread elsewhere in the process made every
  pulse 5 ms late (``ttl_wire_bench.py --busy-threads 1``: source delay p50 5.0 ms). The
  process's switch interval is therefore :data:`SWITCH_INTERVAL_S` (below the sources'
  200 µs final spin, so the GIL is theirs by the edge) while any granted thread runs, and
  what it was once the last one has ended (:func:`thread_done`); the cost, more frequent
  GIL hand-offs between busy threads, is small.
- A pulse thread that falls behind (every deadline already past when it gets to it: a
  rate beyond what Python can pulse, or a slow listener) would hold a CPU against every
  ordinary task; :class:`PulseThreadPriority` makes it ordinary again after
  :data:`BEHIND_LIMIT` overdue pulses in a row, and real-time again once it keeps up.
- libzmq *aborts the process* when it cannot apply a context's thread priority, so
  :func:`wire_context` asks only after a probe thread has been granted the same policy.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
import threading

import zmq

logger = logging.getLogger(__name__)

PRIORITY = 10  # SCHED_FIFO 1..99: above every ordinary task, below the kernel's IRQ threads (50)
ENV = "OMS_REALTIME"
_OFF = frozenset({"0", "off", "no", "false"})
_PR_SET_TIMERSLACK = 29
SWITCH_INTERVAL_S = 100e-6  # the GIL reaches a waiting pulse thread within this (plus the holder's current C call)
BEHIND_LIMIT = 1000  # overdue pulses in a row before a pulse thread gives up real-time priority

_probe_lock = threading.Lock()
_probed: bool | None = None
_refusal_logged = False
_switch_holders = 0  # granted threads running (they hold the short switch interval)
_saved_switch_interval: float | None = None  # what the interval was before the first of them


def enabled() -> bool:
    """True unless ``OMS_REALTIME`` turns real-time scheduling off."""
    return os.environ.get(ENV, "").strip().lower() not in _OFF


def available() -> bool:
    """Whether threads of this process may run ``SCHED_FIFO`` at :data:`PRIORITY` (probed once,
    in a throwaway thread, so no thread of the caller changes)."""
    global _probed
    if not enabled() or not sys.platform.startswith("linux"):
        return False
    with _probe_lock:
        if _probed is None:
            granted: list[bool] = []
            probe = threading.Thread(target=lambda: granted.append(_set_fifo()), name="oms-realtime-probe")
            probe.start()
            probe.join()
            _probed = granted == [True]
        return _probed


def make_current_thread_realtime(what: str) -> bool:
    """Run the calling thread ``SCHED_FIFO`` at :data:`PRIORITY` where allowed; True if it does.

    Call it first thing in the pulse-carrying thread. Where it is refused, the thread keeps
    its policy with a 1 ns timer slack, and the first refusal in the process is logged.
    Call :func:`thread_done` with the result when the thread's work ends."""
    if available() and _set_fifo():
        _shorten_switch_interval(what)
        return True
    _tighten_timer_slack()
    _log_refusal(what)
    return False


class PulseThreadPriority:
    """The scheduling of one pulse thread: ``start()`` first thing in the thread, then
    ``note(overdue)`` once per pulse (True when its deadline had passed before the thread
    got to it). Used only from that thread."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.realtime = False
        self._granted = False
        self._overdue_run = 0

    def start(self) -> bool:
        self.realtime = self._granted = make_current_thread_realtime(self.what)
        self._overdue_run = 0
        return self.realtime

    def stop(self) -> None:
        """The thread's work is over (call it last, in a ``finally``)."""
        thread_done(self._granted)
        self._granted = False

    def note(self, overdue: bool) -> None:
        if not overdue:
            if self._overdue_run >= BEHIND_LIMIT and available():  # demoted, and keeping up again
                self.realtime = _set_fifo()
            self._overdue_run = 0
            return
        self._overdue_run += 1
        if self._overdue_run == BEHIND_LIMIT and self.realtime:
            self.realtime = not _set_ordinary()
            logger.info(
                "%s: %d pulses in a row overdue, it cannot keep up; ordinary priority until it does",
                self.what, BEHIND_LIMIT,
            )


def wire_context() -> zmq.Context:
    """A ZeroMQ context whose I/O thread runs ``SCHED_FIFO`` where allowed (else a plain one).
    Create it before its first socket: that is when libzmq starts the thread."""
    context = zmq.Context()
    if available():
        context.set(zmq.THREAD_SCHED_POLICY, os.SCHED_FIFO)
        context.set(zmq.THREAD_PRIORITY, PRIORITY)
    return context


def _set_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(PRIORITY))
    except (OSError, AttributeError):  # EPERM / no RT budget / not Linux
        return False
    return True


def thread_done(granted: bool) -> None:
    """A thread that :func:`make_current_thread_realtime` answered ``granted`` ends: the last
    granted thread to end gives the process its switch interval back (unless changed since)."""
    global _switch_holders, _saved_switch_interval
    if not granted:
        return
    with _probe_lock:
        _switch_holders -= 1
        if _switch_holders == 0 and _saved_switch_interval is not None:
            if abs(sys.getswitchinterval() - SWITCH_INTERVAL_S) < 1e-7:  # still ours (stored in whole µs)
                sys.setswitchinterval(_saved_switch_interval)
            _saved_switch_interval = None


def _shorten_switch_interval(what: str) -> None:
    global _switch_holders, _saved_switch_interval
    with _probe_lock:
        _switch_holders += 1
        before = sys.getswitchinterval()
        if before <= SWITCH_INTERVAL_S:
            return
        _saved_switch_interval = before
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    logger.info(
        "%s runs real-time; this process's GIL switch interval lowered from %g ms to %g ms while it runs",
        what, before * 1e3, SWITCH_INTERVAL_S * 1e3,
    )


def _set_ordinary() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        return False
    return True


def _tighten_timer_slack() -> None:
    """A sleeping ordinary thread wakes up to 50 µs (the default slack) after its timeout; ask for 1 ns."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):  # an unusual libc: the default slack stays
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)


def _log_refusal(what: str) -> None:
    global _refusal_logged
    with _probe_lock:
        first, _refusal_logged = not _refusal_logged, True
    if first:
        reason = (
            f"is off ({ENV}={os.environ.get(ENV, '')})"
            if not enabled()
            else f"is not permitted (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {PRIORITY})"
        )
        logger.info(
            "%s runs at ordinary priority: real-time scheduling %s; pulses may be late on a busy host",
            what, reason,
        )
