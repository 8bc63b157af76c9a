"""The local-server daemon's link to the global server: registration on every new
connection, the ``sync_records`` sent every 0.1 s and ``telemetry`` every interval, each
loop on a thread of its own (``daemon.py`` owns one ``ServerLink`` and its threads)."""

from __future__ import annotations

import logging
import os
import threading
from typing import TYPE_CHECKING

from acquisition.local_server.telemetry import sync_record_batches
from global_server.protocol.control import ControlTimeout, RemoteError
from global_server.protocol.messages import PROTOCOL_VERSION, Register, Registered

if TYPE_CHECKING:
    from acquisition.local_server.daemon import LocalServer

# the daemon's logger: these records keep the source they had before the split
log = logging.getLogger("acquisition.local_server.daemon")

SOFTWARE_VERSION = "0.1.0"
SYNC_RECORDS_INTERVAL_S = 0.1  # frames reach the global server well inside [sync] frame_wait_ms (500 ms)


class ServerLink:
    """Reads the daemon's session, recorder and state (under its command lock) and sends
    through its control client; registered means registered on the present connection."""

    def __init__(self, daemon: LocalServer) -> None:
        self._daemon = daemon
        self._registered = False
        self._registered_on = -1  # the client's connection count at the last registration
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        self._threads = [threading.Thread(target=self._link_loop, name="sync-records", daemon=True),
                         # Telemetry is built on a thread of its own: it reads every camera's health (each
                         # read waits for the camera's lock, held by a grab thread waiting for its next
                         # frame), and the sync records must never wait for that (they left in one-second
                         # bursts: stalls).
                         threading.Thread(target=self._telemetry_loop, name="telemetry", daemon=True)]
        for thread in self._threads:
            thread.start()

    def join(self) -> None:
        for thread in self._threads:
            thread.join()

    def flush_sync_records(self) -> None:
        d = self._daemon
        recorder = d.recorder
        if recorder is None or d.session is None or not d.client.server_alive:
            return
        for message in sync_record_batches(d.host, d.session, recorder):
            d.client.send(message)

    def _link_loop(self) -> None:
        """Every 0.1 s: the server's presence and connection are watched (an absence of
        more than the heartbeat timeout, 1.5 s, is never missed, nor a global server that
        restarted faster: a new connection means a new registration), and the sync records
        filed since the last tick are sent. Nothing slow runs here (telemetry has its own loop)."""
        d = self._daemon
        while not d._done.wait(SYNC_RECORDS_INTERVAL_S):
            try:
                if not self._linked():
                    continue  # nothing goes to a server that has not accepted this host
                with d._lock:
                    self.flush_sync_records()
            except Exception:  # the sync records never stop the daemon
                log.exception("sync records failed")

    def _linked(self) -> bool:
        """Registered with the server on the present connection (registering where not)."""
        client = self._daemon.client
        if not client.server_alive or client.connections != self._registered_on:
            self._registered = False
        if not client.server_alive:
            return False
        if not self._registered:
            self._register()
        return self._registered

    def _telemetry_loop(self) -> None:
        """Telemetry every interval to a server that registered this host. It is built
        outside the command lock (as ``status`` is): the sync records flushed under that lock
        must not wait for it."""
        d = self._daemon
        interval = d._telemetry_s
        while not d._done.wait(interval):
            try:
                if not (self._registered and d.client.server_alive
                        and d.client.connections == self._registered_on):
                    continue  # the link loop registers; nothing goes to a server that has not accepted this host
                with d._lock:
                    recorder, session, state = d.recorder, d.session, d.state
                d.client.send(d._telemetry_builder.telemetry(recorder, session, state, interval))
            except Exception:  # telemetry never stops the daemon
                log.exception("telemetry failed")

    def _register(self) -> None:
        d = self._daemon
        cameras = [c.name for c in d.rig.cameras_on(d.host)]
        connection = d.client.connections  # read first: a reconnect during the request registers again
        try:
            reply = d.client.request(Register(d.host, SOFTWARE_VERSION, cameras, os.getpid(), d.session), 2.0)
        except RemoteError as exc:
            d._alarm(f"the global server refused registration: {exc}")
            return
        except ControlTimeout:
            return
        if isinstance(reply, Registered):
            self._registered, self._registered_on = True, connection
            log.info("registered with the global server %s (protocol %s)", reply.server_version, PROTOCOL_VERSION)
