"""The controller's links to the local servers: what it knows of each, and talking to one.

:class:`HostLink` is one registered local server. The functions check a ``register``
against the rig and this server's version, ask a new connection who it is (a host found
after a restart of the global server), send one host a request with its failure put in
the operator's words, and make a host's line of ``status``. The controller keeps the
table of links under its lock; nothing here holds a lock or keeps state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from acquisition.rig_model import RigFile
from global_server.protocol import messages as m
from global_server.protocol.control import (
    CommandFailed,
    ControlServer,
    ControlTimeout,
    Peer,
    RemoteError,
)


@dataclass
class HostLink:
    """What the controller knows of one local server."""

    name: str
    peer: bytes
    cameras: tuple[str, ...]
    version: str
    pid: int
    alive: bool = True
    session: str | None = None  # the session it said it records, at registration
    telemetry: m.Telemetry | None = None
    lost_index: int | None = None  # the trigger index when it was lost mid-session
    needs_rejoin: bool = False


def check_register(rig: RigFile, version: str, msg: m.Register) -> None:
    """Refuse a local server of another software version, or not of the rig as it is."""
    if msg.software_version != version:
        raise CommandFailed(
            m.ErrorCode.VERSION_MISMATCH,
            f"local server {msg.host!r} runs openmonkeystudio {msg.software_version}, this global server "
            f"runs {version}: install one version on every host",
        )
    names = [h.name for h in rig.hosts]
    if msg.host not in names:
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"host {msg.host!r} is not in the rig {rig.path} (hosts: {', '.join(names)})",
        )
    expected = [c.name for c in rig.cameras_on(msg.host)]
    if sorted(msg.cameras) != sorted(expected):
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"host {msg.host!r} has cameras {', '.join(msg.cameras) or 'none'}; the rig gives it {', '.join(expected)}",
        )


def missing_hosts(rig: RigFile, links: Mapping[str, HostLink]) -> list[str]:
    """The rig's hosts that have not registered or are lost."""
    return [h.name for h in rig.hosts if not (h.name in links and links[h.name].alive)]


def probe_host(server: ControlServer, rig: RigFile, peer: Peer) -> m.HostStatus | None:
    """A new connection's ``status``, if it is a host of the rig in a session (armed or
    recording); else ``None``."""
    try:
        reply = server.request(peer, m.Status(), 2.0)
    except (RemoteError, ControlTimeout):
        return None
    if not isinstance(reply, m.HostStatus) or reply.host not in {h.name for h in rig.hosts}:
        return None
    if reply.state not in ("armed", "recording") or reply.session is None:
        return None  # a host between sessions registers by itself (and gets its version checked)
    return reply


def found_link(rig: RigFile, peer: Peer, reply: m.HostStatus) -> HostLink:
    """The link of a host that :func:`probe_host` found (it sent no ``register``)."""
    cameras = tuple(c.camera for c in reply.cameras) or tuple(
        c.name for c in rig.cameras_on(reply.host)
    )
    return HostLink(
        reply.host,
        peer.identity,
        cameras,
        "unknown (found after a restart)",
        0,
        session=reply.session,
    )


def ask_host(
    server: ControlServer, host: str, peer: bytes, message: m.Message, timeout_s: float
) -> m.Message:
    """One request to one host; its refusal or silence as a :class:`CommandFailed` naming it."""
    try:
        return server.request(peer, message, timeout_s)
    except RemoteError as exc:
        raise CommandFailed(
            m.ErrorCode.FAILED, f"host {host} refused {message.TYPE}: {exc}"
        ) from None
    except ControlTimeout:
        raise CommandFailed(
            m.ErrorCode.FAILED,
            f"host {host} did not answer {message.TYPE} within {timeout_s:g} s",
        ) from None


def host_status(name: str, link: HostLink | None, fresh: m.HostStatus | None) -> m.HostStatus:
    """A host's line of ``status``: its answer now (``fresh``) or its last telemetry, with
    telemetry's disk and clock alarms."""
    if link is None:
        return m.HostStatus(name, "not connected", None, (), ())
    t = link.telemetry
    alarms = list(t.alarms) if t else []
    if not link.alive:
        alarms.insert(0, "lost: no heartbeat")
    if t is not None and t.disk_fill > 0.9:
        alarms.append(f"disk {t.disk_fill:.0%} full")
    if t is not None and not t.clock_sync.startswith("synchronised"):
        alarms.append(f"clock {t.clock_sync}")
    if fresh is not None:
        alarms += [a for a in fresh.alarms if a not in alarms]
        return m.HostStatus(name, fresh.state, fresh.session, fresh.cameras, tuple(alarms))
    state = (t.state if t else "registered") if link.alive else "lost"
    cameras = t.cameras if t else ()
    return m.HostStatus(name, state, t.session if t else link.session, cameras, tuple(alarms))
