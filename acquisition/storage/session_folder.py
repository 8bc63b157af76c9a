"""The session folder: where a session's ring files, indexes and manifest live.

    SESSION/
      manifest.json                 session id, format version, cameras (see docs/storage.md)
      cameras/NAME/frames.omsr      the camera's ring of frame records (preallocated)
      cameras/NAME/index.omsi       its index: one entry per trigger index (frames and gaps)
      cameras/NAME/archive.mark     what `oms archive` has copied (frees ring space in record mode)
      cameras/NAME/recovery.jsonl   one line per reopen after a crash: what recovery found

The manifest is written by the storage layer at creation; the daemon and the global
server add their own keys later (readers ignore keys they do not know).
"""

from __future__ import annotations

import json
import pathlib
import re
import time
import uuid
from dataclasses import dataclass
from typing import Any

from acquisition.storage.format import FORMAT_VERSION, StorageFormatError
from inference.geometry.atomic_write import atomic_write

MANIFEST = "manifest.json"
CAMERAS = "cameras"
DATA_FILE = "frames.omsr"
INDEX_FILE = "index.omsi"
ARCHIVE_MARK = "archive.mark"
RECOVERY_LOG = "recovery.jsonl"
MANIFEST_FORMAT = "oms-session"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")


def check_camera_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"camera name must be 1..32 characters of letters, digits, '_', '.', '-' "
            f"(not starting with '.', '_' or '-'), got {name!r}"
        )
    return name


def camera_folder(session: pathlib.Path, camera: str) -> pathlib.Path:
    return pathlib.Path(session) / CAMERAS / check_camera_name(camera)


def write_json_atomically(path: pathlib.Path, document: dict[str, Any]) -> None:
    """Write, fsync, rename, fsync the folder: a reader sees the old or the new file, whole."""
    with atomic_write(path, binary=False) as handle:
        json.dump(document, handle, indent=2, sort_keys=True)
        handle.write("\n")


@dataclass(frozen=True)
class Manifest:
    session_id: uuid.UUID
    cameras: tuple[str, ...]
    created_ns: int
    document: dict[str, Any]  # the whole manifest, keys of other writers included


def new_manifest(session_id: uuid.UUID, cameras: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    return {
        "format": MANIFEST_FORMAT,
        "format_version": FORMAT_VERSION,
        "session_id": str(session_id),
        "created_ns": time.time_ns(),
        "cameras": cameras,
        **extra,
    }


def read_manifest(session: pathlib.Path) -> Manifest:
    """Load and check ``SESSION/manifest.json``; errors name the file and what was expected."""
    path = pathlib.Path(session) / MANIFEST
    if not pathlib.Path(session).is_dir():
        raise StorageFormatError(f"{session}: not a folder (expected a session folder)")
    if not path.is_file():
        raise StorageFormatError(f"{path}: missing (expected the session manifest of a session folder)")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StorageFormatError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(document, dict) or document.get("format") != MANIFEST_FORMAT:
        raise StorageFormatError(f"{path}: not an OMS session manifest (expected format {MANIFEST_FORMAT!r})")
    version = document.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise StorageFormatError(
            f"{path}: format_version {version!r} is not one this reader knows (1..{FORMAT_VERSION})"
        )
    try:
        session_id = uuid.UUID(document["session_id"])
        names = tuple(check_camera_name(c["name"]) for c in document["cameras"])
        created_ns = int(document["created_ns"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StorageFormatError(f"{path}: malformed manifest ({exc})") from None
    return Manifest(session_id, names, created_ns, document)


@dataclass(frozen=True)
class ArchiveMark:
    """What ``oms archive`` has copied of one camera: every record with seq < ``seq``,
    ending at logical offset ``end``; the record-mode writer may overwrite up to there."""

    seq: int = 1
    end: int = 0
    destination: str = ""


def read_archive_mark(camera_dir: pathlib.Path) -> ArchiveMark:
    path = pathlib.Path(camera_dir) / ARCHIVE_MARK
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        return ArchiveMark(int(document["seq"]), int(document["end"]), str(document.get("destination", "")))
    except FileNotFoundError:
        return ArchiveMark()
    except (ValueError, KeyError, TypeError) as exc:
        raise StorageFormatError(f"{path}: malformed archive mark ({exc})") from None


def write_archive_mark(camera_dir: pathlib.Path, mark: ArchiveMark) -> None:
    write_json_atomically(
        pathlib.Path(camera_dir) / ARCHIVE_MARK,
        {"seq": mark.seq, "end": mark.end, "destination": mark.destination},
    )
