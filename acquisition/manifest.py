"""The session manifest: one ``session-manifest.json`` per host in each session folder (beside the storage layer's ``manifest.json``, which identifies the folder and its format) (docs/manifest.md).

Written by the host's local server when a session is finalized (and rewritten as it
goes, so a crash leaves the latest one), merged by the global server into the session
report (``global_server.session_report``). It says what the session was (rig and
calibration with their digests, camera serials and settings, software versions, the
metadata an NWB file needs) and what it holds (per camera: frames expected and
received, every gap with its kind and trigger-index range, the digests of its index
files). JSON, tagged with its format and version; readers tolerate unknown fields and
refuse a newer major version, a missing field or a mistyped one, naming it.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import pathlib
import platform
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Any

from acquisition.local_server.sync_records import Gap
from inference.geometry.atomic_write import write_text_atomic

MANIFEST_FORMAT = "oms-session-manifest"
MANIFEST_VERSION = 1
MANIFEST_FILE = "session-manifest.json"  # manifest.json is the storage layer's folder identity
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class ManifestError(ValueError):
    """A manifest is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class SessionMetadata:
    subject: str = ""
    experimenter: str = ""
    protocol: str = ""
    notes: str = ""


@dataclass(frozen=True)
class FileDigest:
    path: str  # relative to the session folder (index files) or as the operator gave it (rig)
    sha256: str

    def __post_init__(self) -> None:
        if not _SHA256.match(self.sha256):
            raise ValueError(
                f"sha256 of {self.path!r} must be 64 lowercase hex digits, got {self.sha256!r}"
            )


@dataclass(frozen=True)
class TriggerRecord:
    device: str  # the rig's [trigger] device
    rate_hz: float
    pulses_emitted: int | None  # None until the trigger stopped (or where nothing counted)
    counted_by_device: bool  # the trigger box counts its pulses; the 33120A does not


@dataclass(frozen=True)
class CameraManifest:
    name: str
    serial: str
    backend: str
    settings: Mapping[str, Any]  # the rig's CameraSettings, enums as their values
    frames_expected: int
    frames_received: int  # distinct trigger indices filed
    frames_duplicate: int = 0
    frames_late: int = 0
    frames_unassignable: int = 0
    gaps: tuple[Gap, ...] = ()
    index_files: tuple[FileDigest, ...] = ()

    @property
    def gap_indices(self) -> int:
        return sum(g.length for g in self.gaps)


@dataclass(frozen=True)
class HostManifest:
    session: str
    host: str
    folder: str  # the session folder on this host
    state: str  # the session state when written (global_server.session_state values)
    started_utc: str | None
    stopped_utc: str | None
    metadata: SessionMetadata
    rig: FileDigest | None
    calibration: FileDigest | None
    software: Mapping[str, str]
    trigger: TriggerRecord | None
    cameras: tuple[CameraManifest, ...]
    format: str = MANIFEST_FORMAT
    version: int = MANIFEST_VERSION

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n"

    @classmethod
    def from_dict(cls, data: object, source: str = MANIFEST_FILE) -> HostManifest:
        return _read_manifest(data, source)

    def write(self, folder: str | os.PathLike[str]) -> pathlib.Path:
        """Write ``folder/session-manifest.json`` atomically (a reader never sees half a manifest)."""
        path = pathlib.Path(folder) / MANIFEST_FILE
        write_text_atomic(path, self.to_json())
        return path


def read_manifest(path: str | os.PathLike[str]) -> HostManifest:
    """A ``session-manifest.json`` (or the session folder that holds one)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / MANIFEST_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ManifestError(f"{path}: no such manifest") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{path}: not valid JSON: {exc}") from None
    return _read_manifest(data, str(path))


def sha256_of(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def file_digest(
    path: str | os.PathLike[str], relative_to: str | os.PathLike[str] | None = None
) -> FileDigest:
    path = pathlib.Path(path)
    name = path.relative_to(relative_to) if relative_to is not None else path
    return FileDigest(name.as_posix(), sha256_of(path))


def verify_index_files(manifest: HostManifest, folder: str | os.PathLike[str]) -> list[str]:
    """One line per index file that is missing or whose digest differs (empty: all good)."""
    problems = []
    for cam in manifest.cameras:
        for digest in cam.index_files:
            path = pathlib.Path(folder) / digest.path
            if not path.is_file():
                problems.append(f"camera {cam.name!r}: index file {digest.path} is missing")
            elif (actual := sha256_of(path)) != digest.sha256:
                problems.append(
                    f"camera {cam.name!r}: index file {digest.path} has sha256 {actual}, "
                    f"the manifest says {digest.sha256}"
                )
    return problems


def software_versions() -> dict[str, str]:
    """Versions a session's data depend on (the appliance, Python, NumPy, OpenCV, ...)."""
    out = {"python": platform.python_version()}
    for dist in (
        "openmonkeystudio",
        "numpy",
        "opencv-python-headless",
        "pyzmq",
        "msgpack",
        "harvesters",
        "PyGObject",
    ):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            continue
    return out


def settings_dict(settings: object) -> dict[str, Any]:
    """A settings dataclass as JSON values (enums by their value, None kept)."""
    return {
        k: (v.value if isinstance(v, enum.Enum) else v)
        for k, v in dataclasses.asdict(settings).items()
    }  # type: ignore[call-overload]


# -- JSON in and out ----------------------------------------------------------------------


def _plain(value: object) -> Any:
    if isinstance(value, Gap):
        return value.to_dict()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


@dataclass
class _Reader:
    source: str
    where: list[str] = field(default_factory=list)

    def fail(self, key: str, expected: str, value: object) -> ManifestError:
        at = ".".join([*self.where, key])
        return ManifestError(f"{self.source}: {at} must be {expected}, got {value!r}")

    def table(self, data: object, key: str) -> Mapping[str, Any]:
        if not isinstance(data, Mapping):
            raise self.fail(key, "an object", data)
        return data

    def take(
        self,
        data: Mapping[str, Any],
        key: str,
        kind: type | tuple[type, ...],
        expected: str,
        *,
        optional: bool = False,
    ) -> Any:
        if key not in data:
            if optional:
                return None
            at = ".".join([*self.where, key])
            raise ManifestError(f"{self.source}: missing field {at}")
        value = data[key]
        if value is None and optional:
            return None
        if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
            raise self.fail(key, expected, value)
        return value

    def count(
        self,
        data: Mapping[str, Any],
        key: str,
        *,
        optional: bool = False,
        default: int | None = None,
    ) -> int | None:
        if optional and key not in data:
            return default
        value = self.take(data, key, int, "an integer >= 0", optional=optional)
        if value is not None and value < 0:
            raise self.fail(key, "an integer >= 0", value)
        return value

    def text(self, data: Mapping[str, Any], key: str, *, optional: bool = False) -> str | None:
        return self.take(data, key, str, "a string", optional=optional)

    def digest(self, data: Mapping[str, Any], key: str) -> FileDigest | None:
        raw = self.take(data, key, Mapping, "an object with path and sha256", optional=True)
        if raw is None:
            return None
        self.where.append(key)
        try:
            return FileDigest(self.text(raw, "path"), self._sha(raw))
        finally:
            self.where.pop()

    def _sha(self, raw: Mapping[str, Any]) -> str:
        value = self.text(raw, "sha256")
        if not _SHA256.match(value):
            raise self.fail("sha256", "64 lowercase hex digits", value)
        return value


def _read_manifest(data: object, source: str) -> HostManifest:
    r = _Reader(source)
    top = r.table(data, "manifest")
    if top.get("format") != MANIFEST_FORMAT:
        raise r.fail("format", repr(MANIFEST_FORMAT), top.get("format"))
    version = r.count(top, "version")
    if version > MANIFEST_VERSION:
        raise ManifestError(
            f"{source}: manifest version {version} is newer than this reader's {MANIFEST_VERSION}: upgrade the appliance"
        )
    meta = r.take(top, "metadata", Mapping, "an object")
    r.where.append("metadata")
    metadata = SessionMetadata(
        **{
            k: r.text(meta, k, optional=True) or ""
            for k in ("subject", "experimenter", "protocol", "notes")
        }
    )
    r.where.pop()
    software = r.take(top, "software", Mapping, "an object of names and versions")
    if not all(isinstance(v, str) for v in software.values()):
        raise r.fail("software", "an object of names and versions (strings)", software)
    trigger = None
    raw_trigger = r.take(top, "trigger", Mapping, "an object", optional=True)
    if raw_trigger is not None:
        r.where.append("trigger")
        rate = r.take(raw_trigger, "rate_hz", (int, float), "a number > 0")
        if not rate > 0:
            raise r.fail("rate_hz", "a number > 0", rate)
        trigger = TriggerRecord(
            r.text(raw_trigger, "device"), float(rate), r.count(raw_trigger, "pulses_emitted", optional=True),
            r.take(raw_trigger, "counted_by_device", bool, "true or false"),
        )  # fmt: skip
        r.where.pop()
    cameras = []
    for i, raw in enumerate(r.take(top, "cameras", list, "a list of cameras")):
        r.where.append(f"cameras[{i}]")
        cameras.append(_read_camera(r, r.table(raw, "")))
        r.where.pop()
    return HostManifest(
        session=r.text(top, "session"),
        host=r.text(top, "host"),
        folder=r.text(top, "folder"),
        state=r.text(top, "state"),
        started_utc=r.text(top, "started_utc", optional=True),
        stopped_utc=r.text(top, "stopped_utc", optional=True),
        metadata=metadata,
        rig=r.digest(top, "rig"),
        calibration=r.digest(top, "calibration"),
        software=dict(software),
        trigger=trigger,
        cameras=tuple(cameras),
        version=version,
    )


def _read_camera(r: _Reader, raw: Mapping[str, Any]) -> CameraManifest:
    gaps = []
    for j, g in enumerate(r.take(raw, "gaps", list, "a list of gap records")):
        try:
            gaps.append(Gap.from_dict(g))
        except (TypeError, ValueError) as exc:
            raise ManifestError(f"{r.source}: {'.'.join(r.where)}.gaps[{j}]: {exc}") from None
    index_files = []
    for j, d in enumerate(r.take(raw, "index_files", list, "a list of files with their sha256")):
        r.where.append(f"index_files[{j}]")
        d = r.table(d, "")
        index_files.append(FileDigest(r.text(d, "path"), r._sha(d)))
        r.where.pop()
    return CameraManifest(
        name=r.text(raw, "name"),
        serial=r.text(raw, "serial"),
        backend=r.text(raw, "backend"),
        settings=dict(r.take(raw, "settings", Mapping, "an object")),
        frames_expected=r.count(raw, "frames_expected"),
        frames_received=r.count(raw, "frames_received"),
        frames_duplicate=r.count(raw, "frames_duplicate", optional=True, default=0),
        frames_late=r.count(raw, "frames_late", optional=True, default=0),
        frames_unassignable=r.count(raw, "frames_unassignable", optional=True, default=0),
        gaps=tuple(gaps),
        index_files=tuple(index_files),
    )


def cameras_by_name(
    manifests: Sequence[HostManifest],
) -> dict[str, tuple[HostManifest, CameraManifest]]:
    """Every camera of the hosts' manifests; a camera on two hosts is an error naming both."""
    out: dict[str, tuple[HostManifest, CameraManifest]] = {}
    for m in manifests:
        for cam in m.cameras:
            if cam.name in out:
                raise ManifestError(
                    f"camera {cam.name!r} appears in the manifests of hosts {out[cam.name][0].host!r} and {m.host!r}"
                )
            out[cam.name] = (m, cam)
    return out
