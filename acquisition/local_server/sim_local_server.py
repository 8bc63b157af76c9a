"""A simulated local server: a real control-plane peer whose cameras are simulated.

It speaks the wire protocol (docs/protocol.md) to the global server exactly as the
local-server daemon does (register, configure, preflight, arm, start, stop, status,
session report, shutdown; the trigger verbs when it owns the trigger), and its cameras
answer pulses from the simulated TTL wire (``trigger.ttl_wire``). Each pulse gives each
camera one sync record (trigger index, frame id, device and clock-corrected times), sent
to the global server in batches with the gap records, and one telemetry message a
second. No pixels: it is the control and sync plane of a host, for ``oms sync-check
--sim``, the controller's tests and the global-server benchmark.

Faults (:class:`Fault`, module ``sim_faults``) act on one camera at one trigger index, as on a real rig:
``drop`` (exposed, lost in transport: the frame id advances), ``miss`` (the camera
missed the pulse: the frame id does not advance), ``late`` (reaches its host after the index
is final), ``drift`` (its clock runs ``index`` ppm fast), ``preflight`` (its camera check
fails). The host that owns the trigger runs a ``SimulatedTriggerBus`` published on the
wire. ``python -m acquisition.local_server.sim_local_server --help`` runs one in a
process of its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import logging
import os
import pathlib
import shutil
import signal
import sys
import threading
import time
from collections.abc import Sequence

from acquisition.local_server.sim_camera_stream import SimCameraStream, gap_record
from acquisition.local_server.sim_faults import Fault, FaultKind
from acquisition.local_server.sim_trigger_port import SimTriggerPort
from acquisition.manifest import (
    HostManifest,
    SessionMetadata,
    TriggerRecord,
    software_versions,
)
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed, ControlClient, ControlTimeout, RemoteError
from global_server.protocol.curve import load_client_keys
from trigger.observe import Pulse
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import TtlWirePublisher, TtlWireReceiver

__all__ = ["Fault", "FaultKind", "SimLocalServer", "main"]  # Fault, FaultKind: from sim_faults

logger = logging.getLogger(__name__)

BATCH_S = 0.05  # sync records go out at least this often
TELEMETRY_S = 1.0
LATE_S = 0.8  # a late frame arrives this long after its pulse: past the default frame_wait_ms


class SimLocalServer(SimTriggerPort):
    """One host's local server with simulated cameras; see the module docstring."""

    def __init__(
        self,
        control: str,
        host: str,
        cameras: Sequence[str],
        wire: str,
        folder: str | os.PathLike[str],
        *,
        owns_trigger: bool = False,
        faults: Sequence[Fault] = (),
        keys: str | os.PathLike[str] | None = None,
        software_version: str | None = None,
        heartbeat_interval_s: float = 0.5,
    ) -> None:
        if not cameras:
            raise ValueError(f"sim local server {host!r} needs at least one camera")
        unknown = sorted({f.camera for f in faults} - set(cameras))
        if unknown:
            raise ValueError(
                f"sim local server {host!r}: faults name cameras it does not have: {', '.join(unknown)}"
            )
        self.host = host
        self.camera_names = tuple(cameras)
        self.faults = tuple(faults)
        self.software_version = software_version or software_versions().get(
            "openmonkeystudio", "unknown"
        )
        self.root = pathlib.Path(folder)
        self._wire_endpoint = wire
        self._lock = threading.Lock()
        self._pulse_seen = threading.Condition(self._lock)
        self._state = "idle"
        self._session: str | None = None
        self._metadata: dict[str, object] = {}
        self._folder: pathlib.Path | None = None
        self._cameras: dict[str, SimCameraStream] = {}
        self._records: list[m.SyncRecord] = []
        self._gaps: list[m.GapRecord] = []
        self._pulses = 0  # pulses this host saw this session
        self._started_utc: str | None = None
        self._stopped_utc: str | None = None
        self._manifest: HostManifest | None = None
        self._receiver: TtlWireReceiver | None = None
        self._closing = threading.Event()
        self._timers: list[threading.Timer] = []
        self._bus: SimulatedTriggerBus | None = None
        self._publisher: TtlWirePublisher | None = None
        if owns_trigger:
            self._bus = SimulatedTriggerBus("realtime")
            self._publisher = TtlWirePublisher(wire, name=f"{host}-ttl-wire")
            self._publisher.attach(self._bus)
        handlers = {
            m.Configure: self._configure, m.Preflight: self._preflight, m.Arm: self._arm, m.Start: self._start,
            m.Stop: self._stop, m.Status: self._status, m.SessionReportRequest: self._report, m.Shutdown: self._shutdown,
        }  # fmt: skip
        if self._bus is not None:
            handlers.update(self._trigger_handlers())
        client_keys = None if keys is None else load_client_keys(keys)
        self.client = ControlClient(
            control,
            handlers,
            keys=client_keys,
            heartbeat_interval_s=heartbeat_interval_s,
            name=f"local-server-{host}",
        )
        self.registered = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, name=f"{host}-sender", daemon=True)
        self._sender.start()

    # -- the link ---------------------------------------------------------------------------

    def _register(self) -> None:
        with self._lock:
            session = self._session if self._state in ("armed", "recording") else None
        reply = self.client.request(
            m.Register(self.host, self.software_version, self.camera_names, os.getpid(), session),
            timeout_s=5.0,
        )
        if not isinstance(reply, m.Registered):
            raise RemoteError("failed", f"expected registered, got {reply.TYPE}")
        self.registered.set()

    def _send_loop(self) -> None:
        """(Re-)register whenever the server is heard anew; send batches and telemetry."""
        alive = False
        next_telemetry = 0.0
        while not self._closing.wait(BATCH_S):
            now_alive = self.client.server_alive
            if now_alive and not alive:
                try:
                    self._register()
                except (ControlTimeout, RemoteError) as exc:
                    logger.warning("%s: registration failed: %s", self.host, exc)
                    self.registration_error = str(exc)
                    continue
            alive = now_alive
            if not alive:
                self.registered.clear()
                continue
            self._flush()
            if time.monotonic() >= next_telemetry:
                next_telemetry = time.monotonic() + TELEMETRY_S
                self.client.send(self._telemetry())

    def _flush(self) -> None:
        with self._lock:
            records, self._records = self._records, []
            gaps, self._gaps = self._gaps, []
            session = self._session
        if session is not None and (records or gaps):
            for start in range(0, max(len(records), 1), 4096):  # well under the message limit
                self.client.send(
                    m.SyncRecords(
                        self.host, session, tuple(records[start : start + 4096]), tuple(gaps)
                    )
                )
                gaps = []

    def _telemetry(self) -> m.Telemetry:
        usage = shutil.disk_usage(self.root if self.root.exists() else "/")
        with self._lock:
            return m.Telemetry(
                host=self.host, sent_ns=time.monotonic_ns(), session=self._session, state=self._state,
                cameras=self._camera_telemetry(), disk_write_mb_s=0.0, disk_fill=usage.used / usage.total,
                cpu_percent=0.0, memory_percent=0.0, clock_sync="synchronised (one machine: CLOCK_MONOTONIC)",
            )  # fmt: skip

    def _camera_telemetry(self) -> tuple[m.CameraTelemetry, ...]:
        return tuple(c.telemetry() for c in self._cameras.values())

    # -- the session -----------------------------------------------------------------------

    def _require(self, verb: str, *states: str) -> None:
        if self._state not in states:
            raise CommandFailed(
                m.ErrorCode.ILLEGAL_STATE,
                f"{self.host}: {verb} is not legal in state {self._state!r} (needs {' or '.join(states)})",
            )

    def _configure(self, msg: m.Configure, peer: object) -> m.Message:
        with self._lock:
            self._require("configure", "idle", "configured", "finalized")
            folder = self.root / msg.session
            folder.mkdir(parents=True, exist_ok=True)
            self._session, self._metadata, self._folder = msg.session, dict(msg.metadata), folder
            self._cameras = {
                n: SimCameraStream(n, [f for f in self.faults if f.camera == n])
                for n in self.camera_names
            }
            self._records, self._gaps, self._pulses, self._manifest = [], [], 0, None
            self._state = "configured"
            (folder / "rig.toml").write_text(msg.rig_toml, encoding="utf-8")
        return m.Ack("configured")

    def _preflight(self, msg: m.Preflight, peer: object) -> m.Message:
        with self._lock:
            self._require("preflight", "configured")
            usage = shutil.disk_usage(self.root)
            checks = [
                m.PreflightCheck("free_space", usage.free > 0, f"{usage.free / 1e9:.1f} GB free")
            ]
            failing = {f.camera for f in self.faults if f.kind is FaultKind.PREFLIGHT}
            for name in self.camera_names:
                ok = name not in failing
                checks.append(
                    m.PreflightCheck(
                        "camera",
                        ok,
                        "answers, triggered on Line0"
                        if ok
                        else "does not answer (simulated fault)",
                        "" if ok else f"check {name}'s cable and power",
                        name,
                    )
                )
        return m.PreflightReport(self.host, all(c.passed for c in checks), tuple(checks))

    def _arm(self, msg: m.Arm, peer: object) -> m.Message:
        with self._lock:
            self._require("arm", "configured")
        receiver = TtlWireReceiver(self._wire_endpoint, name=f"{self.host}-ttl")
        if not receiver.wait_connected(5.0):  # a beacon arrived: the subscription is through
            receiver.close()
            raise CommandFailed(
                m.ErrorCode.FAILED, f"{self.host}: no TTL wire at {self._wire_endpoint} within 5 s"
            )
        receiver.subscribe(self._on_pulse)
        with self._lock:
            self._receiver = receiver
            self._state = "armed"
        return m.Armed(self.host, self.camera_names)

    def _start(self, msg: m.Start, peer: object) -> m.Message:
        with self._lock:
            self._require("start", "armed")
            self._state = "recording"
            self._started_utc = _utc_now()
        return m.Ack("recording")

    def _on_pulse(self, pulse: Pulse) -> None:
        now = time.monotonic_ns()
        late: list[m.SyncRecord] = []
        with self._lock:
            if self._state not in ("armed", "recording"):
                return
            k = pulse.index
            for cam in self._cameras.values():
                record, gap = cam.answer(k, pulse.edge_time_ns, now)
                if gap is not None:
                    self._gaps.append(gap_record(gap))
                if record is not None:
                    (late if k in cam.late else self._records).append(record)
            self._pulses = k + 1
            self._pulse_seen.notify_all()
        for record in late:
            timer = threading.Timer(LATE_S, self._deliver_late, (record,))
            timer.daemon = True
            self._timers.append(timer)
            timer.start()

    def _deliver_late(self, record: m.SyncRecord) -> None:
        with self._lock:  # the frame reaches its host now
            self._records.append(dataclasses.replace(record, host_time_ns=time.monotonic_ns()))

    def _stop(self, msg: m.Stop, peer: object) -> m.Message:
        with self._lock:
            self._require("stop", "armed", "recording")
            last = msg.last_trigger_index
            if last is not None:  # drain: every camera has seen the last pulse (or 10 s passed)
                self._pulse_seen.wait_for(lambda: self._pulses > last, timeout=10.0)
            self._state = "draining"
            receiver, self._receiver = self._receiver, None
        if receiver is not None:
            receiver.close()
        for timer in self._timers:
            timer.join(LATE_S + 1.0)
        with self._lock:
            end = self._pulses - 1 if last is None else last
            for cam in self._cameras.values():
                gap = cam.finish(end)
                if gap is not None:
                    self._gaps.append(gap_record(gap))
            self._stopped_utc = _utc_now()
            self._state = "finalized"
            self._manifest = self._host_manifest(end + 1)
            assert self._folder is not None
            self._manifest.write(self._folder)
        self._flush()
        return m.Ack("finalized", str(self._folder))

    def _host_manifest(self, expected: int) -> HostManifest:
        meta = self._metadata
        metadata = SessionMetadata(
            *(str(meta.get(k, "")) for k in ("subject", "experimenter", "protocol", "notes"))
        )
        trigger = None
        if self._bus is not None:
            status = self._bus.status()
            trigger = TriggerRecord(
                "sim", status.rate_hz or 0.0, status.pulses_emitted, status.counts_pulses
            )
        cameras = tuple(c.manifest(expected) for c in self._cameras.values())
        return HostManifest(
            self._session or "", self.host, str(self._folder), self._state, self._started_utc, self._stopped_utc,
            metadata, None, None, software_versions(), trigger, cameras,
        )  # fmt: skip

    def _status(self, msg: m.Status, peer: object) -> m.Message:
        with self._lock:
            return m.HostStatus(self.host, self._state, self._session, self._camera_telemetry())

    def _report(self, msg: m.SessionReportRequest, peer: object) -> m.Message:
        with self._lock:
            manifest = self._manifest
            if manifest is None or manifest.session != msg.name:
                raise CommandFailed(
                    m.ErrorCode.FAILED, f"{self.host}: no manifest of session {msg.name!r} yet"
                )
            cams = {
                c.name: m.CameraReport(c.frames_expected, c.frames_received, len(c.gaps))
                for c in manifest.cameras
            }
            return m.SessionReport(
                msg.name, manifest.state, sum(c.expected for c in cams.values()), sum(c.received for c in cams.values()),
                sum(c.gaps for c in cams.values()), cams, {self.host: manifest.folder}, manifest.to_dict(),
            )  # fmt: skip

    def _shutdown(self, msg: m.Shutdown, peer: object) -> m.Message:
        threading.Thread(target=self._closing.set, daemon=True).start()
        return m.Ack(self._state, "shutting down")

    # -- lifetime --------------------------------------------------------------------------

    def wait_closed(self, timeout_s: float | None = None) -> bool:
        return self._closing.wait(timeout_s)

    def close(self) -> None:
        self._closing.set()
        self._sender.join(2.0)
        with self._lock:
            receiver, self._receiver = self._receiver, None
        for timer in self._timers:
            timer.cancel()
        if receiver is not None:
            receiver.close()
        self.client.close()
        if self._bus is not None:
            self._bus.close()
        if self._publisher is not None:
            self._publisher.close()

    def __enter__(self) -> SimLocalServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m acquisition.local_server.sim_local_server",
        description=__doc__.split("\n")[0],
    )
    parser.add_argument("--control", required=True, help="the global server's control endpoint")
    parser.add_argument("--host", required=True)
    parser.add_argument("--cameras", required=True, help="comma-separated camera names")
    parser.add_argument("--wire", required=True, help="the simulated TTL wire's endpoint")
    parser.add_argument("--folder", required=True, help="where session folders go")
    parser.add_argument("--owns-trigger", action="store_true")
    parser.add_argument("--inject", action="append", default=[], metavar="KIND:CAMERA:INDEX")
    parser.add_argument("--keys", default=None)
    parser.add_argument("--software-version", default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"{args.host}: %(levelname)s %(message)s")
    try:
        faults = [Fault.parse(text) for text in args.inject]
        server = SimLocalServer(
            args.control, args.host, args.cameras.split(","), args.wire, args.folder, owns_trigger=args.owns_trigger,
            faults=faults, keys=args.keys, software_version=args.software_version,
        )  # fmt: skip
    except (ValueError, OSError) as exc:
        print(f"sim local server: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: server._closing.set())
    try:
        server.wait_closed()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
