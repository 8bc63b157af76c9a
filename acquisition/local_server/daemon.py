"""The local-server daemon: one per camera host (``oms local-server --rig RIG --host NAME``).

It connects to the global server's control socket (``[endpoints] control``; CURVE with
``--keys``), registers with its protocol and software versions, and answers the
global server's commands (docs/protocol.md): ``configure`` (open and configure the
host's cameras, create the session folder ``VOLUME/SESSION/HOST``), ``preflight``,
``arm`` (every camera streams, waiting for pulses), ``start``, ``stop``, ``status``,
``shutdown``; on the host that the rig's ``[trigger]`` names, also ``trigger_arm``,
``trigger_start``, ``trigger_stop`` and ``trigger_status``; ``session_report_request``
is answered with the host's session manifest (``host_manifest.py``), rewritten every few
seconds while recording and from the volume at ``stop``. Every 0.1 s it sends the
``sync_records`` filed since the last; every second, from a thread of its own, ``telemetry``.

It records whether or not the global server is there: when the server goes, frames keep
going to the ring; when it comes back (or on any new connection, however quick the
server's restart), the daemon registers again (naming its session). ``configure``'s rig
must agree with ``--rig`` for this host's cameras (else it is refused, naming the difference).
The session it records is named in ``VOLUME/.HOST.active.json``; a daemon started (after
``kill -9``) with that file present reopens the session folder (storage recovery), arms
at once and goes on, the indices it missed written as ``down`` gaps.

Sim cameras (``backend = "sim"``) see the simulated TTL wire: the trigger host publishes
its sim bus there, every host's cameras subscribe (``--ttl-wire``, else the rig's
``[trigger] wire``, else ``ipc://VOLUME/.oms-ttl-wire``).
"""

from __future__ import annotations

import logging
import os
import pathlib
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from acquisition.cameras.protocol import CameraBackend, CameraError
from acquisition.livetap import host_tap_prefix
from acquisition.local_server import host_preflight as pf
from acquisition.local_server.host_manifest import (
    SessionFacts,
    frames_on_volume,
    metadata_from,
)
from acquisition.local_server.host_recorder import HostRecorder
from acquisition.local_server.manifest_writer import ManifestWriter, utc_now
from acquisition.local_server.rig_check import rig_difference
from acquisition.local_server.server_link import ServerLink
from acquisition.local_server.session_marker import SessionMarker
from acquisition.local_server.sim_cameras import sim_backend_for
from acquisition.local_server.telemetry import TelemetryBuilder
from acquisition.local_server.trigger_port import TriggerPort
from acquisition.manifest import (
    MANIFEST_FILE,
    ManifestError,
    file_digest,
    read_manifest,
)
from acquisition.rig_model import CameraBackendKind
from acquisition.rigfile import load_rig_file
from acquisition.storage import VolumeFull
from global_server.protocol.control import CommandFailed, ControlClient
from global_server.protocol.curve import load_client_keys
from global_server.protocol.messages import (
    Ack,
    Arm,
    Armed,
    CameraReport,
    Configure,
    ErrorCode,
    HostStatus,
    Preflight,
    PreflightReport,
    SessionReport,
    SessionReportRequest,
    Shutdown,
    Start,
    Status,
    Stop,
    TriggerArm,
    TriggerStart,
    TriggerStatusReport,
    TriggerStatusRequest,
    TriggerStop,
)
from trigger.protocol import TriggerGenerator

log = logging.getLogger(__name__)

TELEMETRY_INTERVAL_S = 1.0
SESSION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class DaemonState:
    IDLE = "idle"
    CONFIGURED = "configured"
    ARMED = "armed"
    RECORDING = "recording"
    STOPPED = "stopped"


class LocalServer:
    def __init__(self, rig_path: str | os.PathLike[str], host: str, *, keys_dir: str | os.PathLike[str] | None = None,
                 ttl_wire: str | None = None, backend: CameraBackend | None = None,
                 ring_overrides: dict | None = None, heartbeat_interval_s: float = 0.5,
                 telemetry_interval_s: float = TELEMETRY_INTERVAL_S, tap_dir: str = "/dev/shm") -> None:
        self.rig_path = pathlib.Path(rig_path)
        self.rig = load_rig_file(self.rig_path)
        names = [h.name for h in self.rig.hosts]
        if host not in names:
            raise ValueError(f"{self.rig_path}: no [[host]] named {host!r} (hosts: {', '.join(map(repr, names))})")
        if not self.rig.cameras_on(host):
            raise ValueError(f"{self.rig_path}: host {host!r} runs no camera")
        self.host = host
        # keys first: a bad key folder must fail before any wire, bus or camera is opened
        keys = load_client_keys(keys_dir) if keys_dir is not None else None
        self.volume = self.rig.volume_of(host)
        self.volume.mkdir(parents=True, exist_ok=True)
        self._ring_overrides = ring_overrides or {}
        self.tap_dir = tap_dir  # where the live tap's shared memory goes (the pose worker's --tap-dir)
        self._lock = threading.RLock()  # commands vs telemetry
        self.state = DaemonState.IDLE
        self.session: str | None = None
        self.recorder: HostRecorder | None = None
        self._done = threading.Event()
        self._telemetry_s = telemetry_interval_s
        self._telemetry_builder = TelemetryBuilder(host, self.volume, pf.clock_sync_state())
        self._alarms: list[str] = []
        self._marker = SessionMarker(self.volume, host)
        self._facts: SessionFacts | None = None  # the session's metadata, rig and calibration digests
        self._received_base: dict[str, int] = {}  # frames on the volume when a session was resumed
        self._manifests = ManifestWriter(self)  # the session manifest: manifest_writer.py
        self._link = ServerLink(self)
        sim = all(c.backend is CameraBackendKind.SIM for c in self.rig.cameras_on(host))
        self.ttl_endpoint = ttl_wire or self.rig.trigger.wire or f"ipc://{self.volume}/.oms-ttl-wire"
        self.trigger: TriggerPort | None = None
        self._wire_receiver = None
        self.backend: CameraBackend | None = None
        try:
            self._open_parts(host, sim, backend, keys, heartbeat_interval_s)
        except BaseException:
            self._close_parts()  # nothing half-opened stays behind (threads, sockets, cameras)
            raise
        self._resume()
        self._link.start()  # registration, sync records, telemetry: server_link.py
        self._manifests.start()
        # The generator's count is read on its own thread: a serial status query (seconds
        # on a 33120A) must never hold back the sync records the telemetry loop sends.
        self._count_thread = threading.Thread(
            target=self.trigger.count_loop, name="trigger-count", daemon=True,
            args=(self._done, self._telemetry_s, self._recording, self._note_trigger_count, self._alarm))
        self._count_thread.start()

    @property
    def owns_trigger(self) -> bool:
        return self.rig.trigger.host == self.host

    @property
    def generator(self) -> TriggerGenerator | None:
        return None if self.trigger is None else self.trigger.generator

    @generator.setter
    def generator(self, generator: TriggerGenerator | None) -> None:
        assert self.trigger is not None
        self.trigger.generator = generator

    def _open_parts(self, host: str, sim: bool, backend: CameraBackend | None, keys: object,
                    heartbeat_interval_s: float) -> None:
        """The trigger bus and its wire, the camera backend, the control client."""
        self.trigger = TriggerPort(self.rig, host, self.ttl_endpoint)
        if backend is None:
            if not sim:
                from acquisition.cameras import create_backend

                kinds = {c.backend for c in self.rig.cameras_on(host)}
                if len(kinds) != 1:
                    raise ValueError(f"host {host!r} mixes camera backends {sorted(k.value for k in kinds)}; one per host")
                backend = create_backend(kinds.pop().value)
            else:
                from trigger.ttl_wire import TtlWireReceiver

                self._wire_receiver = TtlWireReceiver(self.ttl_endpoint, name=f"{host} ttl-wire")
                backend = sim_backend_for(self.rig, host, self._wire_receiver)
        self.backend = backend
        handlers = {
            Configure: self._configure, Preflight: self._preflight, Arm: self._arm, Start: self._start,
            Stop: self._stop, Status: self._status, Shutdown: self._shutdown,
            TriggerArm: self._trigger_arm, TriggerStart: self._trigger_start, TriggerStop: self._trigger_stop,
            TriggerStatusRequest: self._trigger_status, SessionReportRequest: self._session_report,
        }
        self.client = ControlClient(self.rig.endpoints.control, handlers, keys=keys,  # type: ignore[arg-type]
                                    heartbeat_interval_s=heartbeat_interval_s, name=f"local-server-{host}")

    def _close_parts(self) -> None:
        if getattr(self, "client", None) is not None:
            self.client.close()
        if self.trigger is not None:
            self.trigger.close()
        if self._wire_receiver is not None:
            self._wire_receiver.close()
        if self.backend is not None and hasattr(self.backend, "close"):
            self.backend.close()

    # --- resuming the session of the active marker ------------------------------------
    def _folder(self, session: str) -> pathlib.Path:
        return self._marker.folder(session)

    def _resume(self) -> None:
        found = self._marker.read()
        if found is None:
            return
        session, facts = found
        folder = self._folder(session)
        log.warning("resuming session %s from %s (the previous daemon did not stop it)", session, folder)
        try:
            self.recorder = self._new_recorder(folder)
            self._received_base = {name: frames_on_volume(folder, name, 2**62) for name in self.recorder.grabbers}
            self.recorder.arm()
        except (CameraError, ValueError, OSError) as exc:
            self._alarm(f"session {session}: cannot resume from {folder}: {exc}")
            self.recorder = None
            return
        self._facts = facts
        self.session, self.state = session, DaemonState.RECORDING
        self._alarm(f"session {session}: resumed after a restart; the indices missed are 'down' gaps")

    def _new_recorder(self, folder: pathlib.Path) -> HostRecorder:
        from acquisition.storage import RingConfig

        storage = self.rig.storage
        ring = replace(RingConfig(mode=storage.mode, encoding=storage.encoding, jpeg_quality=storage.jpeg_quality),
                       **self._ring_overrides)
        return HostRecorder(self.rig, self.host, self.backend, folder, pulses=self._wire_receiver, ring=ring,
                            live_tap_prefix=host_tap_prefix(self.host), live_tap_directory=self.tap_dir,
                            manifest={"rig": str(self.rig_path)})

    # --- command handlers (the client's handler thread, in arrival order) -------------
    def _require(self, *states: str) -> None:
        if self.state not in states:
            raise CommandFailed(ErrorCode.ILLEGAL_STATE, f"local server {self.host} is {self.state}; this needs {' or '.join(states)}")

    def _check_session(self, session: str) -> None:
        if self.session is not None and session != self.session:
            raise CommandFailed(ErrorCode.ILLEGAL_STATE, f"local server {self.host} has session {self.session!r}, not {session!r}")

    def _configure(self, message: Configure, peer) -> Ack:
        with self._lock:
            self._require(DaemonState.IDLE, DaemonState.STOPPED)
            if not SESSION_NAME.match(message.session):
                raise CommandFailed(ErrorCode.FAILED, f"session name {message.session!r}: 1-64 letters, digits, '_', '.', '-'")
            folder = self._folder(message.session)
            if folder.exists():
                raise CommandFailed(ErrorCode.FAILED, f"session {message.session!r} exists on this host ({folder}); choose a new name")
            if message.rig_toml:
                problem = rig_difference(self.rig, self.host, message.rig_toml)
                if problem is not None:
                    raise CommandFailed(ErrorCode.FAILED, f"configure: {problem}; this local server was started with "
                                                          f"--rig {self.rig_path}: start it with the global server's rig file")
            try:
                recorder = self._new_recorder(folder)
                facts = self._session_facts(message, folder)
            except (CameraError, VolumeFull, ValueError, OSError) as exc:
                shutil.rmtree(folder, ignore_errors=True)  # it did not exist: leave no half-made rings
                raise CommandFailed(ErrorCode.FAILED, f"configure: {exc}") from exc
            self._marker.write(facts)
            self.recorder, self.session, self.state = recorder, message.session, DaemonState.CONFIGURED
            self._facts, self._received_base, self._manifests.last = facts, {}, None
            return Ack(self.state, f"{len(recorder.grabbers)} cameras configured; session folder {folder}")

    def _session_facts(self, message: Configure, folder: pathlib.Path) -> SessionFacts:
        """The rig and calibration the global server sent are kept in the session folder
        (``rig.toml``, ``calibration.toml``) and named by digest in the manifest."""
        digests = []
        for name, text, own in (("rig.toml", message.rig_toml, self.rig_path),
                                ("calibration.toml", message.calibration_toml, self.rig.calibration)):
            if text:
                path = folder / name
                path.write_text(text, encoding="utf-8")
                digests.append(file_digest(path, folder))
            elif own is not None and own.is_file():
                digests.append(file_digest(own))
            else:
                digests.append(None)
        return SessionFacts(message.session, metadata_from(message.metadata or {}), *digests)

    def _preflight(self, message: Preflight, peer) -> PreflightReport:
        with self._lock:
            self._require(DaemonState.CONFIGURED)
            self._check_session(message.session)
            assert self.recorder is not None
            cameras = self.rig.cameras_on(self.host)
            load = pf.HostLoad.of(cameras, self.rig.trigger.config.rate_hz, self.rig.storage.encoding)
            measured = pf.write_probe(self.volume)
            checks = [
                pf.receive_buffer_check(load, cameras), pf.mtu_check(cameras),
                pf.free_space_check(self.volume, load, message.planned_duration_s, measured),
                pf.bandwidth_check(load, measured),
                *pf.camera_checks(cameras, {n: g.camera for n, g in self.recorder.grabbers.items() if g.camera},
                                  self.rig.trigger.config.rate_hz),
                pf.clock_check(pf.clock_sync_state()),
            ]
            return PreflightReport(self.host, all(c.passed for c in checks), checks)

    def _arm(self, message: Arm, peer) -> Armed:
        with self._lock:
            self._require(DaemonState.CONFIGURED)
            self._check_session(message.session)
            assert self.recorder is not None
            try:
                self.recorder.arm()
            except CameraError as exc:
                raise CommandFailed(ErrorCode.FAILED, f"arm: {exc}") from exc
            self.state = DaemonState.ARMED
            return Armed(self.host, list(self.recorder.grabbers))

    def _start(self, message: Start, peer) -> Ack:
        with self._lock:
            self._require(DaemonState.ARMED, DaemonState.RECORDING)
            self._check_session(message.session)
            if self._facts is not None and self._facts.started_utc is None:
                self._facts = replace(self._facts, started_utc=utc_now())
                self._marker.write(self._facts)
            self.state = DaemonState.RECORDING
            return Ack(self.state)

    def _stop(self, message: Stop, peer) -> Ack:
        with self._lock:
            self._require(DaemonState.ARMED, DaemonState.RECORDING, DaemonState.CONFIGURED)
            self._check_session(message.session)
            assert self.recorder is not None
            pulses = None if message.last_trigger_index is None else message.last_trigger_index + 1
            if pulses is None:
                pulses = self.recorder.timeline.pulses_emitted(time.monotonic_ns())
            drained = self.recorder.stop(pulses) if self.state != DaemonState.CONFIGURED else True
            self._link.flush_sync_records()
            status = self.recorder.status()
            manifest = self._manifests.finish("finalized", pulses, message.last_trigger_index is not None)
            self.recorder.close()
            self.recorder = None
            self._marker.remove()
            self.state = DaemonState.STOPPED
            frames = sum(s.committed for s in status)
            unwritten = "" if manifest is not None else "; no session manifest (see the alarms)"
            return Ack(self.state, f"{frames} frames committed" + ("" if drained else "; the writers did not drain in 30 s")
                       + unwritten)

    # --- the session manifest ---------------------------------------------------------
    def _session_report(self, message: SessionReportRequest, peer) -> SessionReport:
        with self._lock:
            manifest = self._manifests.last
            if manifest is None or manifest.session != message.name:
                path = self._folder(message.name) / MANIFEST_FILE if SESSION_NAME.match(message.name) else None
                if path is None or not path.is_file():
                    raise CommandFailed(ErrorCode.FAILED, f"local server {self.host}: no session {message.name!r}")
                try:  # a session stopped before this daemon started (or one still recording)
                    manifest = read_manifest(path)
                except ManifestError as exc:
                    raise CommandFailed(ErrorCode.FAILED, f"local server {self.host}: {exc}") from None
        cams = {c.name: CameraReport(c.frames_expected, c.frames_received, len(c.gaps)) for c in manifest.cameras}
        return SessionReport(message.name, manifest.state, sum(c.expected for c in cams.values()),
                             sum(c.received for c in cams.values()), sum(c.gaps for c in cams.values()), cams,
                             {self.host: manifest.folder}, manifest.to_dict())

    def _status(self, message: Status, peer) -> HostStatus:
        return HostStatus(self.host, self.state, self.session, self._telemetry_builder.cameras(self.recorder, 1.0),
                          self._alarms[-32:])

    def _shutdown(self, message: Shutdown, peer) -> Ack:
        self._done.set()
        return Ack("shutting_down")

    # --- the trigger generator (the host [trigger] names) ---------------------------
    def _trigger_arm(self, message: TriggerArm, peer) -> Ack:
        self.trigger.arm(message.rate_hz, message.duty_cycle)
        return Ack("trigger_armed")

    def _trigger_start(self, message: TriggerStart, peer) -> Ack:
        self.trigger.start(message.pulses)
        return Ack("trigger_running")

    def _trigger_stop(self, message: TriggerStop, peer) -> Ack:
        self.trigger.stop()
        return Ack("trigger_stopped")

    def _trigger_status(self, message: TriggerStatusRequest, peer) -> TriggerStatusReport:
        return self.trigger.report(self._note_trigger_count)

    def _recording(self) -> bool:
        return self.recorder is not None and self.state == DaemonState.RECORDING

    def _note_trigger_count(self, emitted: int, asked_ns: int, answered_ns: int) -> None:
        """A counting box's count while recording goes to this host's pulse timeline."""
        recorder = self.recorder
        if recorder is not None and self.state == DaemonState.RECORDING:
            recorder.note_trigger_count(emitted, asked_ns, answered_ns)

    # --- alarms ------------------------------------------------------------------------
    def _alarm(self, text: str) -> None:
        log.warning("%s", text)
        self._alarms.append(text)
        del self._alarms[:-256]

    # --- running ------------------------------------------------------------------------
    def wait(self, timeout_s: float | None = None) -> bool:
        """Until ``shutdown`` (True) or the timeout."""
        return self._done.wait(timeout_s)

    def request_shutdown(self) -> None:
        self._done.set()

    def close(self) -> None:
        """Stop recording cleanly (a signal or ``shutdown``): the session is stopped."""
        self._done.set()
        self._link.join()
        self._manifests.join()
        self._count_thread.join()
        with self._lock:
            if self.recorder is not None:
                pulses = self.recorder.timeline.pulses_emitted(time.monotonic_ns())
                self.recorder.stop(pulses)
                self._manifests.finish("aborted", pulses, False)  # stopped by a signal, not by the global server
                self.recorder.close()
                self.recorder = None
                self._marker.remove()
        self._close_parts()


Factory = Callable[..., LocalServer]
