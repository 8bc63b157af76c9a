"""``oms session verify``: re-read every record and checksum of a session folder."""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

from acquisition.storage.format import StorageFormatError
from acquisition.storage.recovery import RecoveryReport, recover
from acquisition.storage.ring_files import RingFiles
from acquisition.storage.session_folder import camera_folder, read_manifest


@dataclass(frozen=True)
class CameraVerdict:
    camera: str
    report: RecoveryReport | None  # None when the camera's files could not be opened
    error: str | None = None

    @property
    def corrupt(self) -> bool:
        return self.error is not None or bool(self.report.torn_entries or self.report.torn_records)

    def line(self) -> str:
        if self.report is None:
            return f"{self.camera}: CORRUPT: {self.error}"
        r = self.report
        gaps = ", ".join(f"{kind} {n}" for kind, n in sorted(r.gaps.items())) or "none"
        flag = "CORRUPT" if self.corrupt else "ok"
        return (f"{self.camera}: {flag}: {r.frames} frames, gaps: {gaps}; torn entries {r.torn_entries}, "
                f"corrupt records {r.torn_records}"
                + (f", overwritten by the ring {r.overwritten}" if r.overwritten else "")
                + (", an uncommitted tail record" if r.uncommitted_tail else ""))


def verify_session(session: pathlib.Path) -> list[CameraVerdict]:
    """One verdict per camera of the manifest; raises StorageFormatError without a manifest."""
    manifest = read_manifest(session)
    verdicts = []
    for name in manifest.cameras:
        try:
            files = RingFiles(camera_folder(session, name))
        except (StorageFormatError, OSError) as exc:
            verdicts.append(CameraVerdict(name, None, str(exc)))
            continue
        try:
            verdicts.append(CameraVerdict(name, recover(files, verify_all=True)))
        finally:
            files.close()
    return verdicts
