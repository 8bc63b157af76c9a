"""The local server's session manifest (``session-manifest.json``, docs/manifest.md), written at stop.

Per camera: frames expected (the session's pulses), frames filed, and every gap record of
``gaps.jsonl``; the rig and calibration digests, the session's metadata and the trigger's
count where this host owns it. The global server reads it from the session folder when it
can see that folder (one machine, a shared mount).
"""

from __future__ import annotations

import datetime
import json
import logging
import pathlib
from collections.abc import Mapping, Sequence

from acquisition.local_server.sync_records import Gap
from acquisition.manifest import (
    CameraManifest,
    HostManifest,
    SessionMetadata,
    TriggerRecord,
    file_digest,
    settings_dict,
    software_versions,
)
from acquisition.rig_model import RigFile

log = logging.getLogger(__name__)


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def read_gaps(path: pathlib.Path) -> dict[str, list[Gap]]:
    """The gap records of a ``gaps.jsonl`` by camera (a torn last line, from a kill, is skipped)."""
    gaps: dict[str, list[Gap]] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return gaps
    for number, line in enumerate(lines, 1):
        try:
            data = json.loads(line)
            data.pop("reason", None)
            data.pop("recorded_ns", None)
            gap = Gap.from_dict(data)
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("%s line %d: not a gap record (%s); left out of the manifest", path, number, exc)
            continue
        gaps.setdefault(gap.camera, []).append(gap)
    return gaps


def host_manifest(
    rig: RigFile,
    host: str,
    session: str,
    folder: pathlib.Path,
    *,
    frames_filed: Mapping[str, int],
    expected: int,
    started_utc: str | None,
    metadata: Mapping[str, object],
    trigger: TriggerRecord | None,
    gaps_file: str = "gaps.jsonl",
) -> HostManifest:
    gaps = read_gaps(folder / gaps_file)
    cameras: Sequence = tuple(
        CameraManifest(
            c.name, c.serial, c.backend.value, settings_dict(c.settings), expected,
            frames_filed.get(c.name, 0), gaps=tuple(gaps.get(c.name, ())),
        )
        for c in rig.cameras_on(host)
    )  # fmt: skip
    meta = SessionMetadata(*(str(metadata.get(k, "")) for k in ("subject", "experimenter", "protocol", "notes")))
    return HostManifest(
        session, host, str(folder), "finalized", started_utc, utc_now(), meta,
        file_digest(rig.path), file_digest(rig.calibration) if rig.calibration is not None else None,
        software_versions(), trigger, cameras,
    )  # fmt: skip
