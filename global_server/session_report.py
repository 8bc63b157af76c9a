"""The session report: the hosts' manifests merged (what ``oms session report`` shows).

``to_dict()`` is the JSON of ``oms session report --json``: at least ``frames_expected``,
``frames_received`` and ``gaps`` (counts over the session), ``cameras`` (per camera name:
``expected``, ``received``, ``gaps``), ``folders`` (the session folder on each host) and
``state``. See docs/manifest.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from acquisition.local_server.sync_records import GapKind
from acquisition.manifest import HostManifest, ManifestError, SessionMetadata, cameras_by_name
from global_server.session_state import SessionState, parse_state

# Which state a session with disagreeing hosts is in: a failure anywhere wins, then the
# least advanced host (a host still draining means the session is still draining).
_STATE_ORDER = (
    SessionState.FAILED, SessionState.ABORTED, SessionState.IDLE, SessionState.CONFIGURED,
    SessionState.PREFLIGHT, SessionState.ARMED, SessionState.RECORDING, SessionState.DRAINING,
    SessionState.FINALIZED,
)  # fmt: skip


@dataclass(frozen=True)
class CameraReport:
    host: str
    serial: str
    expected: int
    received: int
    gaps: int  # gap records
    gap_indices: int  # trigger indices they cover
    gaps_by_kind: dict[str, int]  # trigger indices per GapKind value
    duplicates: int
    late: int
    unassignable: int


@dataclass(frozen=True)
class SessionReport:
    session: str
    state: SessionState
    frames_expected: int
    frames_received: int
    gaps: int
    gap_indices: int
    cameras: dict[str, CameraReport]  # rig order as the manifests list them
    folders: dict[str, str]  # host -> session folder
    metadata: SessionMetadata
    started_utc: str | None
    stopped_utc: str | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "state": self.state.value,
            "frames_expected": self.frames_expected,
            "frames_received": self.frames_received,
            "gaps": self.gaps,
            "gap_indices": self.gap_indices,
            "cameras": {name: asdict(cam) for name, cam in self.cameras.items()},
            "folders": dict(self.folders),
            "metadata": asdict(self.metadata),
            "started_utc": self.started_utc,
            "stopped_utc": self.stopped_utc,
        }


def merge_manifests(
    manifests: Sequence[HostManifest], *, state: SessionState | str | None = None
) -> SessionReport:
    """One report from every host's manifest of one session.

    ``state`` is the controller's state where it knows it; otherwise it is derived from
    the hosts' (a failure anywhere wins, then the least advanced host).
    """
    if not manifests:
        raise ManifestError("no manifests to merge")
    session = manifests[0].session
    hosts: dict[str, HostManifest] = {}
    for m in manifests:
        if m.session != session:
            raise ManifestError(
                f"manifests of different sessions: {session!r} (host {manifests[0].host!r}) and {m.session!r} (host {m.host!r})"
            )
        if m.host in hosts:
            raise ManifestError(f"two manifests of host {m.host!r} for session {session!r}")
        hosts[m.host] = m
    host_states = [parse_state(m.state) for m in manifests]
    merged = parse_state(state) if state is not None else min(host_states, key=_STATE_ORDER.index)
    cameras = {}
    for name, (host, cam) in cameras_by_name(manifests).items():
        by_kind = {k.value: 0 for k in GapKind}
        for g in cam.gaps:
            by_kind[g.kind.value] += g.length
        cameras[name] = CameraReport(
            host=host.host, serial=cam.serial, expected=cam.frames_expected, received=cam.frames_received,
            gaps=len(cam.gaps), gap_indices=cam.gap_indices, gaps_by_kind=by_kind,
            duplicates=cam.frames_duplicate, late=cam.frames_late, unassignable=cam.frames_unassignable,
        )  # fmt: skip
    starts = [m.started_utc for m in manifests if m.started_utc]
    stops = [m.stopped_utc for m in manifests if m.stopped_utc]
    first = manifests[0]
    for m in manifests[1:]:
        if m.metadata != first.metadata:
            raise ManifestError(
                f"session {session!r}: hosts {first.host!r} and {m.host!r} disagree on the session metadata"
            )
    return SessionReport(
        session=session,
        state=merged,
        frames_expected=sum(c.expected for c in cameras.values()),
        frames_received=sum(c.received for c in cameras.values()),
        gaps=sum(c.gaps for c in cameras.values()),
        gap_indices=sum(c.gap_indices for c in cameras.values()),
        cameras=cameras,
        folders={h: m.folder for h, m in hosts.items()},
        metadata=first.metadata,
        started_utc=min(starts) if starts else None,  # ISO 8601 UTC strings sort as times
        stopped_utc=max(stops) if stops else None,
    )
