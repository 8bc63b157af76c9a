"""The session controller: the global server's side of the control plane.

It binds the rig's ``[endpoints] control`` (a ``ControlServer``, CURVE with keys), takes
``register`` from each local server (refusing another software version, naming both),
and runs sessions over them, one at a time, each an explicit state machine
(``global_server.session_state``):

- **start**: configure every host (the rig's and calibration's text, the session
  metadata) → pre-flight every host (all must pass, or the start fails naming host,
  camera and check) → arm every host and wait for each ``armed`` → put every host in
  recording → arm and start the trigger on the host that owns it. Handshakes only.
- **stop**: stop the trigger → drain until every camera delivered the last pulse (sync
  health says so) or ``drain_timeout_s`` → ``stop`` every host (it acks when drained and
  its manifest is written) → fetch each host's manifest (``session_report_request``) →
  write the merged report under ``state_dir/NAME/``.
- A host lost mid-session (no heartbeat for 3 intervals) raises an alert at once; the
  others keep recording. When it registers again it rejoins: a host that kept its
  session (a partition) just goes on; one that lost it (restarted) is configured, armed
  and started again, and the trigger indices it was away are ``down`` gaps of each of its
  cameras in the report.
- A global server restarted mid-session rebuilds the session from the hosts: a host
  registering with a session the controller does not know makes it that session's
  controller, in ``recording``.

Sync records and gap records feed :class:`~global_server.sync_health.SyncHealth` with the
rig's ``[sync]`` thresholds; its alarms and the host alerts go to ``subscribe_alerts``
listeners and into ``status``. Operator requests (``session_start``, ``session_stop``,
``status``, ``sessions_list``, ``session_report_request``) arrive on the same socket.

This module is the controller's state, locking and sequencing; its parts live beside it:
``host_links`` (a host's link, the register check, requests to one host, its status
line), ``session_record`` (the session's record and the sync records' intake into it),
``session_checks`` (what a start must pass) and ``session_folder`` (``state.json``,
``report.json`` and reading them back).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import os
import pathlib
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from acquisition.manifest import software_versions
from acquisition.rig_model import RigFile
from global_server import host_links, session_checks, session_folder, session_record
from global_server.host_links import HostLink
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed, ControlServer, Peer, PeerEvent
from global_server.protocol.curve import CurveServerKeys
from global_server.session_folder import REPORT_FILE
from global_server.session_record import INTERVAL_BIN_S, SESSION_NAME, SessionRecord
from global_server.session_state import (
    IllegalTransition,
    SessionCommand,
    SessionState,
    SessionStateMachine,
)
from trigger.observe import Listeners, Subscription

# HostLink, REPORT_FILE, SESSION_NAME and INTERVAL_BIN_S live beside what they describe
# (host_links, session_folder, session_record); importable from here as before.
__all__ = [
    "INTERVAL_BIN_S",
    "MONITOR_S",
    "REPORT_FILE",
    "SESSION_NAME",
    "HostLink",
    "SessionController",
    "appliance_version",
]

logger = logging.getLogger(__name__)

MONITOR_S = 0.1  # sync health advances, auto-stop and rejoin work run this often


def appliance_version() -> str:
    return software_versions().get("openmonkeystudio", "unknown")


class SessionController:
    """See the module docstring. ``endpoint`` defaults to the rig's control endpoint."""

    def __init__(
        self,
        rig: RigFile,
        state_dir: str | os.PathLike[str],
        *,
        endpoint: str | None = None,
        keys: CurveServerKeys | None = None,
        heartbeat_interval_s: float = 0.5,
        request_timeout_s: float = 10.0,
        drain_timeout_s: float = 10.0,
        software_version: str | None = None,
    ) -> None:
        self.rig = rig
        self.state_dir = pathlib.Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.version = software_version or appliance_version()
        self.request_timeout_s = request_timeout_s
        self.drain_timeout_s = drain_timeout_s
        self._rig_text = rig.path.read_text(encoding="utf-8")
        self._calibration_text = (
            rig.calibration.read_text(encoding="utf-8") if rig.calibration else ""
        )
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._session_lock = threading.Lock()  # one start/stop at a time
        self._hosts: dict[str, HostLink] = {}
        self._session: SessionRecord | None = None
        self._alerts: Listeners[str] = Listeners("controller alerts")
        self._records: Listeners[m.SyncRecords] = Listeners("controller sync records")
        self._recent_alerts: deque[str] = deque(maxlen=64)
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(4, len(rig.hosts)), thread_name_prefix="controller"
        )
        self._closing = threading.Event()
        handlers = {
            m.Register: self._on_register, m.Telemetry: self._on_telemetry, m.SyncRecords: self._on_sync_records,
            m.SessionStart: lambda msg, peer: self.start(msg), m.SessionStop: lambda msg, peer: self.request_stop(),
            m.Status: lambda msg, peer: self.status(), m.SessionsList: lambda msg, peer: m.Sessions(self.sessions()),
            m.SessionReportRequest: lambda msg, peer: self.report_message(msg.name),
        }  # fmt: skip
        self.server = ControlServer(
            endpoint or rig.endpoints.control, handlers, keys=keys, heartbeat_interval_s=heartbeat_interval_s,
            name="global-server",
        )  # fmt: skip
        self.endpoint = self.server.endpoint
        self._peers_sub = self.server.subscribe_peers(self._on_peer)
        self._monitor = threading.Thread(
            target=self._monitor_loop, name="controller-monitor", daemon=True
        )
        self._monitor.start()

    # -- observers -------------------------------------------------------------------------

    def subscribe_alerts(self, listener: Callable[[str], None]) -> Subscription:
        """``listener(text)`` for every operator alert (host lost, sync alarm, failure)."""
        return self._alerts.subscribe(listener)

    def subscribe_records(self, listener: Callable[[m.SyncRecords], None]) -> Subscription:
        """``listener(SyncRecords)`` for every batch a host sends (``oms sync-check``)."""
        return self._records.subscribe(listener)

    def _alert(self, text: str) -> None:
        logger.warning("%s", text)
        with self._lock:
            self._recent_alerts.append(text)
        self._alerts.emit(text)

    # -- hosts -----------------------------------------------------------------------------

    def wait_for_hosts(self, timeout_s: float) -> bool:
        """Block until every host of the rig has registered and is alive."""
        with self._changed:
            return self._changed.wait_for(lambda: not self._missing_hosts(), timeout_s)

    def _missing_hosts(self) -> list[str]:
        return host_links.missing_hosts(self.rig, self._hosts)

    def hosts(self) -> tuple[HostLink, ...]:
        with self._lock:
            return tuple(self._hosts.values())

    def _on_register(self, msg: m.Register, peer: Peer) -> m.Message:
        host_links.check_register(self.rig, self.version, msg)
        with self._changed:
            old = self._hosts.get(msg.host)
            link = HostLink(
                msg.host,
                peer.identity,
                tuple(msg.cameras),
                msg.software_version,
                msg.pid,
                session=msg.session,
            )
            session = self._session
            if old is not None:
                link.lost_index = old.lost_index
            if session is None and msg.session is not None:
                self._session = session = self._rebuild(msg.session)
            restarted = session is not None and msg.session != session.machine.name
            if restarted and session.machine.state in (SessionState.RECORDING, SessionState.ARMED):
                link.needs_rejoin = True  # it lost the session: configure, arm and start it again
            self._hosts[msg.host] = link
            self._changed.notify_all()
        if old is not None and not old.alive:
            self._alert(f"host {msg.host} is back (pid {msg.pid})")
        return m.Registered(self.version, self.server.heartbeat_interval_s)

    def _rebuild(self, name: str) -> SessionRecord:
        """A host records a session this (restarted) global server does not know: adopt it."""
        machine = SessionStateMachine(name, SessionState.RECORDING, since_ns=time.monotonic_ns())
        self._alert(f"session {name} rebuilt from the local servers (the global server restarted)")
        rate = self.rig.trigger.config.rate_hz
        return SessionRecord(machine, m.SessionStart(name), rate, rebuilt=True)

    def _on_peer(self, event: PeerEvent) -> None:
        if event.kind == "joined":
            self._pool.submit(self._probe, event.peer)
            return
        with self._lock:
            link = next((h for h in self._hosts.values() if h.peer == event.peer.identity), None)
            if link is None or not link.alive:
                return
            link.alive = False
            session = self._session
            recording = session is not None and session.machine.state is SessionState.RECORDING
            if recording and session is not None and session.timeline is not None:
                link.lost_index = session_record.down_from(session, session.timeline, link.cameras)
        where = (
            f" at trigger index {link.lost_index}"
            if recording and link.lost_index is not None
            else ""
        )
        self._alert(
            f"host {link.name} lost{where}: no heartbeat for {self.server.peer_timeout_s:g} s "
            f"(cameras {', '.join(link.cameras)}); the other hosts keep recording"
        )

    def _probe(self, peer: Peer) -> None:
        """Ask a new connection who it is: after a restart of this global server the local
        servers' heartbeats reconnect without a new ``register``, so they are found here
        (operator commands answer ``unsupported`` and are left alone)."""
        with self._lock:
            if any(h.peer == peer.identity for h in self._hosts.values()):
                return
        reply = host_links.probe_host(self.server, self.rig, peer)
        if reply is None:
            return
        with self._changed:
            known = self._hosts.get(reply.host)
            if known is not None and known.alive and known.peer != peer.identity:
                return  # registered meanwhile on another connection
            if known is not None and known.peer == peer.identity:
                return
            link = host_links.found_link(self.rig, peer, reply)
            if self._session is None:
                self._session = self._rebuild(reply.session)
            self._hosts[reply.host] = link
            self._changed.notify_all()
        self._alert(
            f"host {reply.host} found on the control socket ({reply.state}, session {reply.session or '-'})"
        )

    def _link(self, host: str) -> HostLink:
        with self._lock:
            link = self._hosts.get(host)
        if link is None or not link.alive:
            raise CommandFailed(m.ErrorCode.FAILED, f"host {host} is not connected")
        return link

    def _ask(self, host: str, message: m.Message, timeout_s: float | None = None) -> m.Message:
        link = self._link(host)
        return host_links.ask_host(
            self.server, host, link.peer, message, timeout_s or self.request_timeout_s
        )

    def _ask_all(
        self, hosts: Sequence[str], make: Callable[[str], m.Message], timeout_s: float | None = None
    ) -> dict[str, m.Message | CommandFailed]:
        """The same request to every host at once; each host's reply or failure."""
        futures = {h: self._pool.submit(self._ask, h, make(h), timeout_s) for h in hosts}
        out: dict[str, m.Message | CommandFailed] = {}
        for host, future in futures.items():
            try:
                out[host] = future.result()
            except CommandFailed as exc:
                out[host] = exc
        return out

    # -- telemetry and sync records --------------------------------------------------------

    def _on_telemetry(self, msg: m.Telemetry, peer: Peer) -> None:
        with self._lock:
            link = self._hosts.get(msg.host)
            if link is None or link.peer != peer.identity:
                return None  # not registered on this connection: ignored, as the spec says
            link.telemetry = msg
            session = self._session
            if session is not None:
                session_record.note_drift(session, msg)
        return None

    def _on_sync_records(self, msg: m.SyncRecords, peer: Peer) -> None:
        with self._lock:
            link = self._hosts.get(msg.host)
            session = self._session
            if (
                link is None
                or link.peer != peer.identity
                or session is None
                or session.machine.name != msg.session
            ):
                return None
            session_record.feed_sync_records(session, self.rig, msg)
            self._changed.notify_all()
        self._records.emit(msg)
        return None

    # -- the monitor -----------------------------------------------------------------------

    def _monitor_loop(self) -> None:
        while not self._closing.wait(MONITOR_S):
            try:
                self._monitor_once()
            except Exception:  # the monitor must outlive any one failure; the failure is logged
                logger.exception("controller monitor")

    def _monitor_once(self) -> None:
        alarms = ()
        with self._lock:
            session = self._session
            if (
                session is not None
                and session.health is not None
                and not session.machine.state.final
            ):
                alarms = session.health.advance(time.monotonic_ns())
            rejoin = [h.name for h in self._hosts.values() if h.alive and h.needs_rejoin]
        for alarm in alarms:
            self._alert(f"sync: {alarm.message}")
        for host in rejoin:
            self._rejoin(host)
        recording = session is not None and session.machine.state is SessionState.RECORDING
        if recording and not session.stopping and self._due_to_stop(session):
            session.stopping = True
            self._pool.submit(self._stop_quietly)

    def _due_to_stop(self, session: SessionRecord) -> bool:
        if session.started_ns is None:
            return False
        elapsed_s = (time.monotonic_ns() - session.started_ns) / 1e9
        req = session.request
        if req.duration_s is not None:
            return elapsed_s >= req.duration_s
        if req.pulses is not None and elapsed_s >= req.pulses / session.rate_hz:
            status = self._trigger_status()
            if status is not None and status.pulses_emitted is not None:
                done = status.pulses_emitted >= req.pulses or status.state not in ("running",)
                if done:
                    self._end_pulses(session, status.pulses_emitted)
                return done
            self._end_pulses(session, req.pulses)  # a device that cannot count: the burst asked for
            return True
        return False

    def _end_pulses(self, session: SessionRecord, emitted: int) -> None:
        """The burst is over: sync health awaits no pulse past it and sees no camera stall
        while the stop (trigger stop, drain: seconds on a slow trigger link) runs."""
        with self._lock:
            session.pulses_ended = emitted
            if session.health is not None:
                session.health.end_pulses(emitted)

    def _stop_quietly(self) -> None:
        try:
            self.stop()
        except CommandFailed as exc:
            self._alert(f"automatic stop failed: {exc}")

    def _rejoin(self, host: str) -> None:
        """A restarted host comes back mid-session: configure, arm and start it again."""
        with self._lock:
            session = self._session
            link = self._hosts[host]
            link.needs_rejoin = False
            if session is None or session.machine.state is not SessionState.RECORDING:
                return
            name = session.machine.name
            back = session.timeline.emitted_by(time.monotonic_ns()) if session.timeline else None
        try:
            self._ask(host, self._configure_message(session))
            self._ask(host, m.Arm(name))
            self._ask(host, m.Start(name))
        except CommandFailed as exc:
            self._alert(f"host {host} could not rejoin session {name}: {exc}")
            return
        with self._lock:
            session_record.note_down(session, host, link.cameras, link.lost_index, back)
            link.lost_index = None
        self._alert(
            f"host {host} rejoined session {name}"
            + (f" at trigger index {back}" if back is not None else "")
        )

    # -- sessions --------------------------------------------------------------------------

    def _configure_message(self, session: SessionRecord) -> m.Configure:
        return session_record.configure_message(session, self._rig_text, self._calibration_text)

    def _apply(self, session: SessionRecord, command: SessionCommand, reason: str = "") -> None:
        with self._changed:
            session.machine.apply(command, at_ns=time.monotonic_ns(), reason=reason)
            self._changed.notify_all()

    def start(self, request: m.SessionStart) -> m.SessionState:
        """Run a session's start; the reply names the state (``recording``) or raises."""
        session_checks.check_start_request(request)
        if not self._session_lock.acquire(blocking=False):
            raise CommandFailed(
                m.ErrorCode.FAILED, "the global server is busy starting or stopping a session"
            )
        try:
            return self._start(request)
        finally:
            self._session_lock.release()

    def _start(self, request: m.SessionStart) -> m.SessionState:
        with self._lock:
            session_checks.check_can_start(
                self._session, request, self.state_dir, self._missing_hosts(), self.rig
            )
            session = SessionRecord(
                SessionStateMachine(request.name), request, self.rig.trigger.config.rate_hz
            )
            self._session = session
        hosts = [h.name for h in self.rig.hosts]
        name = request.name
        (self.state_dir / name).mkdir(parents=True)
        try:
            session_checks.expect_replies(
                self._ask_all(hosts, lambda h: self._configure_message(session)), "configure"
            )
            self._apply(session, SessionCommand.CONFIGURE)
            self._apply(session, SessionCommand.PREFLIGHT)
            planned = request.duration_s if request.duration_s is not None else (
                request.pulses / session.rate_hz if request.pulses is not None else None
            )  # fmt: skip
            reports = self._ask_all(hosts, lambda h: m.Preflight(name, planned))
            session_checks.check_preflight(session_checks.expect_replies(reports, "preflight"))
            armed = self._ask_all(hosts, lambda h: m.Arm(name))
            session_checks.check_armed(self.rig, session_checks.expect_replies(armed, "arm"))
            self._apply(session, SessionCommand.ARM)
            session_checks.expect_replies(self._ask_all(hosts, lambda h: m.Start(name)), "start")
            trigger_host = self.rig.trigger.host
            config = self.rig.trigger.config
            self._ask(trigger_host, m.TriggerArm(config.rate_hz, config.duty_cycle))
            session.started_ns = time.monotonic_ns()
            self._ask(trigger_host, m.TriggerStart(request.pulses))
            self._apply(session, SessionCommand.START)
        except CommandFailed as exc:
            self._fail(session, hosts, str(exc))
            raise
        self._write_state(session)
        return m.SessionState(
            name,
            session.machine.state.value,
            f"{len(hosts)} hosts, {len(self.rig.cameras)} cameras",
        )

    def _fail(self, session: SessionRecord, hosts: Sequence[str], reason: str) -> None:
        """A start that failed part way: nothing keeps pulsing or recording."""
        if session.machine.state not in (
            SessionState.IDLE,
            SessionState.CONFIGURED,
            SessionState.PREFLIGHT,
        ):
            with self._lock:
                trigger_alive = (
                    self.rig.trigger.host in self._hosts
                    and self._hosts[self.rig.trigger.host].alive
                )
            if trigger_alive:
                # best effort: the failure being reported is the start's
                with contextlib.suppress(CommandFailed):
                    self._ask(self.rig.trigger.host, m.TriggerStop())
            self._ask_all(
                [h for h in hosts if self._is_alive(h)], lambda h: m.Stop(session.machine.name)
            )
        if not session.machine.state.final:
            self._apply(session, SessionCommand.FAIL, reason)
        self._write_state(session)
        self._alert(f"session {session.machine.name} failed: {reason}")

    def _is_alive(self, host: str) -> bool:
        with self._lock:
            return host in self._hosts and self._hosts[host].alive

    def _trigger_status(self) -> m.TriggerStatusReport | None:
        try:
            reply = self._ask(self.rig.trigger.host, m.TriggerStatusRequest(), 2.0)
        except CommandFailed:
            return None
        return reply if isinstance(reply, m.TriggerStatusReport) else None

    def request_stop(self) -> m.SessionState:
        """The operator's stop: begun on a worker, answered at once with ``draining``.

        The stop waits for the hosts' last sync records, which arrive on the control
        server's one handler thread: the stop must not hold that thread."""
        with self._lock:
            session = self._session
            if session is None or session.machine.state.final or session.machine.state not in (
                SessionState.ARMED, SessionState.RECORDING,
            ):  # fmt: skip
                state = "idle" if session is None else session.machine.state.value
                name = "" if session is None else f" (session {session.machine.name} is {state})"
                raise CommandFailed(m.ErrorCode.ILLEGAL_STATE, f"no session is recording{name}")
            session.stopping = True
        self._pool.submit(self._stop_quietly)
        return m.SessionState(
            session.machine.name, SessionState.DRAINING.value, "stopping: trigger, drain, manifests"
        )

    def stop(self) -> m.SessionState:
        """Stop the running session and write its report; the reply names ``finalized``."""
        if not self._session_lock.acquire(timeout=self.request_timeout_s):
            raise CommandFailed(
                m.ErrorCode.FAILED, "the global server is busy starting or stopping a session"
            )
        try:
            return self._stop()
        finally:
            self._session_lock.release()

    def _stop(self) -> m.SessionState:
        with self._lock:
            session = self._session
            if session is None or session.machine.state.final:
                state = "idle" if session is None else session.machine.state.value
                raise CommandFailed(
                    m.ErrorCode.ILLEGAL_STATE, f"no session is recording (the last one is {state})"
                )
            session.stopping = True
        try:
            self._apply(session, SessionCommand.STOP)
        except IllegalTransition as exc:
            raise CommandFailed(m.ErrorCode.ILLEGAL_STATE, str(exc)) from None
        name = session.machine.name
        emitted: int | None = None
        if self._is_alive(self.rig.trigger.host):
            try:
                self._ask(self.rig.trigger.host, m.TriggerStop())
            except CommandFailed as exc:
                self._alert(f"session {name}: the trigger did not stop: {exc}")
            status = self._trigger_status()
            emitted = status.pulses_emitted if status is not None else None
        with self._changed:
            if emitted is None and session.timeline is not None:
                emitted = session.timeline.emitted_by(time.monotonic_ns())
                if session.request.pulses is not None:  # an estimate; an exact burst emits no more
                    emitted = min(emitted, session.request.pulses)
            if session.health is not None and emitted is not None:
                session.health.end_pulses(emitted)
                # drain: until every camera has the last index (or a gap explains it), or the timeout
                last = emitted - 1
                self._changed.wait_for(lambda: self._drained(session, last), self.drain_timeout_s)
        hosts = [h.name for h in self.rig.hosts if self._is_alive(h.name)]
        last_index = None if emitted is None else emitted - 1
        stops = self._ask_all(
            hosts, lambda h: m.Stop(name, last_index), self.drain_timeout_s + self.request_timeout_s
        )
        problems = [f"{h}: {r}" for h, r in stops.items() if isinstance(r, CommandFailed)]
        reports = self._ask_all(hosts, lambda h: m.SessionReportRequest(name))
        manifests, missing = session_folder.host_manifests(self.rig, name, reports)
        problems += missing
        lost = [h.name for h in self.rig.hosts if h.name not in hosts]
        problems += [f"{h}: not connected at stop; its manifest is on its volume" for h in lost]
        with self._lock:
            closing = (
                session.health.close(emitted)
                if session.health is not None and emitted is not None
                else ()
            )
        for alarm in closing:
            self._alert(f"sync: {alarm.message}")
        # the report first, then the state: whoever sees "finalized" finds the report
        report = session_folder.write_report(
            self.state_dir, session, manifests, emitted, problems, SessionState.FINALIZED
        )
        self._apply(session, SessionCommand.FINALIZE, "; ".join(problems))
        self._write_state(session)
        detail = f"{report['frames_received']} of {report['frames_expected']} frames, {report['gaps']} gaps"
        if problems:
            detail += "; " + "; ".join(problems)
            self._alert(f"session {name}: {'; '.join(problems)}")
        return m.SessionState(name, session.machine.state.value, detail)

    def _drained(self, session: SessionRecord, last: int) -> bool:
        alive_cameras = {c for h in self._hosts.values() if h.alive for c in h.cameras}
        return session_record.drained(session, alive_cameras, last)

    # -- reports (the files of global_server/session_folder.py) ---------------------------

    def _write_state(self, session: SessionRecord) -> None:
        session_folder.write_state(self.state_dir, session)

    def sessions(self) -> tuple[str, ...]:
        """Every session this global server has a folder of, oldest first."""
        return session_folder.sessions(self.state_dir)

    def report(self, name: str) -> dict[str, Any]:
        """The merged report of a finished session (``report.json``)."""
        return session_folder.read_report(self.state_dir, name)

    def report_message(self, name: str) -> m.SessionReport:
        return session_folder.report_message(self.state_dir, name)

    def status(self) -> m.RigStatus:
        """Every host's state now (asked, 1 s at most), with telemetry's disk and clock alarms."""
        alive = [h.name for h in self.rig.hosts if self._is_alive(h.name)]
        fresh = {
            h: r
            for h, r in self._ask_all(alive, lambda h: m.Status(), 1.0).items()
            if isinstance(r, m.HostStatus)
        }
        with self._lock:
            session = self._session
            hosts = [
                host_links.host_status(h.name, self._hosts.get(h.name), fresh.get(h.name))
                for h in self.rig.hosts
            ]
            name = session.machine.name if session else None
            state = session.machine.state.value if session else "idle"
            return m.RigStatus(tuple(hosts), name, state, tuple(self._recent_alerts)[-16:])

    @property
    def session_state(self) -> SessionState | None:
        with self._lock:
            return None if self._session is None else self._session.machine.state

    def wait_for_state(self, states: Sequence[SessionState], timeout_s: float) -> bool:
        with self._changed:
            return self._changed.wait_for(
                lambda: self._session is not None and self._session.machine.state in states,
                timeout_s,
            )

    def timings(self) -> Mapping[str, int | None]:
        """ns on ``time.monotonic_ns``: when the trigger started and the first frame came (bench)."""
        with self._lock:
            s = self._session
            return {
                "started_ns": s.started_ns if s else None,
                "first_record_ns": s.first_pulse_ns if s else None,
            }

    def close(self) -> None:
        self._closing.set()
        self._monitor.join(2.0)
        self._peers_sub.close()
        self.server.close()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> SessionController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
