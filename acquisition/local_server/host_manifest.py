"""The daemon's per-host session manifest (``acquisition.manifest.HostManifest``), built
from a :class:`HostRecorder` and what the global server told the host in ``configure``.

While recording it is rewritten every few seconds from the in-memory counts (cheap; a
crash leaves the latest one). At stop it is written from the volume itself: frames
received are the frame entries of each camera's index below the pulses emitted, the gaps
are those of ``gaps.jsonl`` (which survives a ``kill -9`` and a resume), and each index
file's sha256 is taken after the final sync.
"""

from __future__ import annotations

import json
import logging
import pathlib
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from acquisition.local_server.host_recorder import GAPS_FILE, HostRecorder
from acquisition.local_server.sync_records import Gap
from acquisition.manifest import (
    CameraManifest,
    FileDigest,
    HostManifest,
    SessionMetadata,
    TriggerRecord,
    file_digest,
    settings_dict,
    software_versions,
)
from acquisition.storage import numpy_reader
from acquisition.storage.session_folder import CAMERAS, INDEX_FILE

log = logging.getLogger(__name__)

FRAME_KIND = 1  # numpy_reader.KINDS


@dataclass(frozen=True)
class SessionFacts:
    """What the host knows of its session beyond the recorder (kept in the active marker)."""

    session: str
    metadata: SessionMetadata
    rig: FileDigest | None
    calibration: FileDigest | None
    started_utc: str | None = None

    def to_dict(self) -> dict:
        return {
            "session": self.session, "metadata": self.metadata.__dict__, "started_utc": self.started_utc,
            "rig": None if self.rig is None else self.rig.__dict__,
            "calibration": None if self.calibration is None else self.calibration.__dict__,
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> SessionFacts:
        def digest(raw):
            return None if raw is None else FileDigest(str(raw["path"]), str(raw["sha256"]))

        meta = data.get("metadata") or {}
        return cls(str(data["session"]),
                   SessionMetadata(*(str(meta.get(k, "")) for k in ("subject", "experimenter", "protocol", "notes"))),
                   digest(data.get("rig")), digest(data.get("calibration")), data.get("started_utc"))


def metadata_from(raw: Mapping) -> SessionMetadata:
    """``configure``'s metadata (unknown keys ignored, values as text)."""
    return SessionMetadata(*(str(raw.get(k) or "") for k in ("subject", "experimenter", "protocol", "notes")))


def recorded_gaps(folder: pathlib.Path) -> dict[str, list[Gap]]:
    """Every gap record of ``gaps.jsonl`` by camera (a torn last line is skipped)."""
    out: dict[str, list[Gap]] = defaultdict(list)
    try:
        lines = (folder / GAPS_FILE).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return out
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            gap = Gap.from_dict(json.loads(line))
        except (ValueError, TypeError, KeyError) as exc:
            log.warning("%s line %d: not a gap record (%s); left out of the manifest", folder / GAPS_FILE, n, exc)
            continue
        out[gap.camera].append(gap)
    return out


def frames_on_volume(folder: pathlib.Path, camera: str, expected: int) -> int:
    """Distinct trigger indices below ``expected`` that the camera's index holds a frame for."""
    entries = numpy_reader.index_entries(folder, camera)
    frames = entries["trigger_index"][(entries["kind"] == FRAME_KIND) & (entries["trigger_index"] < expected)]
    return int(np.unique(frames).size)


def build_host_manifest(
    recorder: HostRecorder,
    facts: SessionFacts,
    *,
    state: str,
    expected: int,
    trigger: TriggerRecord | None,
    stopped_utc: str | None = None,
    final: bool = False,
    received_base: Mapping[str, int] | None = None,
) -> HostManifest:
    """``final``: counts and digests from the volume (after the writers drained and synced);
    else the recorder's counts plus ``received_base`` (frames on the volume at a resume)."""
    folder = recorder.folder
    gaps = recorded_gaps(folder)
    counts = {name: g.counts() for name, g in recorder.grabbers.items()}
    cameras = []
    for rig_camera in recorder.rig.cameras_on(recorder.host):
        name = rig_camera.name
        c = counts[name]
        index = folder / CAMERAS / name / INDEX_FILE
        if final:
            received = frames_on_volume(folder, name, expected)
            digests: tuple[FileDigest, ...] = (file_digest(index, folder),) if index.is_file() else ()
        else:
            received = c.filed + (received_base or {}).get(name, 0)
            digests = ()
        cameras.append(CameraManifest(
            name, rig_camera.serial, rig_camera.backend.value, settings_dict(rig_camera.settings),
            frames_expected=expected, frames_received=received, frames_duplicate=c.duplicates,
            frames_late=c.late, frames_unassignable=c.unassignable,
            gaps=tuple(sorted(gaps.get(name, ()), key=lambda g: g.first_index)), index_files=digests,
        ))
    return HostManifest(
        facts.session, recorder.host, str(folder), state, facts.started_utc, stopped_utc, facts.metadata,
        facts.rig, facts.calibration, software_versions(), trigger, tuple(cameras),
    )
