"""The local-server daemon's session manifest writer: the manifest as it stands, every
``MANIFEST_INTERVAL_S`` while recording (a thread of its own), and the final one at
``stop`` from the volume (``daemon.py`` owns one ``ManifestWriter`` and its thread)."""

from __future__ import annotations

import datetime
import logging
import pathlib
import threading
import time
from typing import TYPE_CHECKING

from acquisition.local_server.host_manifest import build_host_manifest
from acquisition.manifest import HostManifest, TriggerRecord
from acquisition.rig_model import TriggerDevice

if TYPE_CHECKING:
    from acquisition.local_server.daemon import LocalServer

# the daemon's logger: these records keep the source they had before the split
log = logging.getLogger("acquisition.local_server.daemon")

MANIFEST_INTERVAL_S = 5.0  # the session manifest is rewritten this often while recording


class ManifestWriter:
    def __init__(self, daemon: LocalServer) -> None:
        self._daemon = daemon
        self.last: HostManifest | None = None  # the last session's final manifest
        self._lock = threading.Lock()  # one writer of session-manifest.json at a time
        self._final: str | None = None  # the session whose final manifest is written
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="manifest", daemon=True)
        self._thread.start()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()

    def _trigger_record(self, pulses: int | None) -> TriggerRecord:
        t = self._daemon.rig.trigger
        counts = t.device in (TriggerDevice.TRIGGERBOX, TriggerDevice.SIM)  # the 33120A does not count
        return TriggerRecord(t.device.value, t.config.rate_hz, pulses, counts)

    def _loop(self) -> None:
        """The manifest as it stands, every ``MANIFEST_INTERVAL_S`` while recording: a thread
        of its own, because its fsync can take a while on a busy volume and the sync
        records must not wait for it."""
        d = self._daemon
        while not d._done.wait(MANIFEST_INTERVAL_S):
            try:
                with d._lock:
                    recorder, facts = d.recorder, d._facts
                    if recorder is None or facts is None or not d._recording():
                        continue
                    expected = recorder.timeline.pulses_emitted(time.monotonic_ns())
                    manifest = build_host_manifest(recorder, facts, state=d.state, expected=expected,
                                                   trigger=self._trigger_record(None),
                                                   received_base=d._received_base)
                with self._lock:  # written outside the command lock; never over the final one
                    if self._final != manifest.session:
                        manifest.write(recorder.folder)
            except (OSError, ValueError) as exc:
                d._alarm(f"session manifest not written: {exc}")
            except Exception:  # the manifest never stops the daemon
                log.exception("manifest failed")

    def finish(self, state: str, pulses: int, counted: bool) -> pathlib.Path | None:
        """The final manifest, from the volume (the writers have drained and synced)."""
        d = self._daemon
        recorder, facts = d.recorder, d._facts
        if recorder is None or facts is None:
            return None
        try:
            manifest = build_host_manifest(recorder, facts, state=state, expected=pulses,
                                           trigger=self._trigger_record(pulses if counted else None),
                                           stopped_utc=utc_now(), final=True)
            with self._lock:
                self._final = manifest.session
                path = manifest.write(recorder.folder)
        except (OSError, ValueError) as exc:
            d._alarm(f"session {facts.session}: final manifest not written: {exc}")
            return None
        self.last = manifest
        return path


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
