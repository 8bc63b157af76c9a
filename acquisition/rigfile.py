"""The rig file (``RIG.toml``, docs/architecture.md; every key is documented in docs/rig.md).

Loaded once into frozen dataclasses; unknown keys, mistyped values, duplicate camera
names or serials and references to undeclared hosts are :class:`ConfigError`\\ s naming
the file, the table and the key. ``[defaults.camera]`` values apply to every
``[[camera]]`` that does not set the key itself (a backend-specific default, such as
``cti``, only to cameras of that backend).
"""

from __future__ import annotations

import ipaddress
import os
import pathlib
import re
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from acquisition.cameras.protocol import CameraSettings
from acquisition.config_schema import (
    ConfigError,
    Field,
    dataclass_fields,
    describe,
    parse_table,
    parse_value,
    require_table,
    unknown_key_error,
)
from acquisition.rig_model import (
    GENTL_PATH_VARIABLE,
    CameraBackendKind,
    Encoding,
    Endpoints,
    RigCamera,
    RigFile,
    RigHost,
    SimSource,
    StorageMode,
    StorageSettings,
    SyncSettings,
    TriggerDevice,
    TriggerSettings,
    backend_counts,
    resolve_cti,
)
from inference.geometry.toml_file import read_toml
from trigger.protocol import TriggerConfig

__all__ = [
    "GENTL_PATH_VARIABLE",
    "CameraBackendKind",
    "ConfigError",
    "Encoding",
    "Endpoints",
    "RigCamera",
    "RigFile",
    "RigHost",
    "SimSource",
    "StorageMode",
    "StorageSettings",
    "SyncSettings",
    "TriggerDevice",
    "TriggerSettings",
    "backend_counts",
    "load_rig_file",
    "parse_rig",
    "resolve_cti",
]

# -- checks used by the schema: each raises ValueError("<what the value must be>") ---------

# Matched with fullmatch: "$" alone also matches before a trailing newline.
_ENDPOINT = re.compile(r"tcp://(\*|[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\]):(\d{1,5})|ipc://.+")
_HOSTNAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?")


def _check_endpoint(value: str) -> None:
    match = _ENDPOINT.fullmatch(value)
    if not match or (match.group(2) and not 1 <= int(match.group(2)) <= 65535):
        raise ValueError("a ZeroMQ address such as 'tcp://10.0.0.1:5550' or 'ipc:///run/oms/control'")


def _check_ip(value: str) -> None:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        raise ValueError("an IP address") from None


def _check_host_address(value: str) -> None:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        if not _HOSTNAME.fullmatch(value):
            raise ValueError("an IP address or host name") from None


def _check_absolute(value: pathlib.Path) -> None:
    if not value.is_absolute():
        raise ValueError("an absolute path (it names a folder on every host)")


# -- schemas -----------------------------------------------------------------------------

SETTINGS_FIELDS = dataclass_fields(CameraSettings)
BACKEND_ONLY_KEYS = {
    "cti": CameraBackendKind.HARVESTERS,
    "address": CameraBackendKind.ARAVIS,
    "source": CameraBackendKind.SIM,
    "scene_seed": CameraBackendKind.SIM,
    "scene_frames": CameraBackendKind.SIM,
}
SIM_DEFAULTS = {"source": SimSource.PATTERN, "scene_seed": 0, "scene_frames": 30}
CAMERA_SCHEMA: dict[str, Field] = {
    "name": Field(str),
    "serial": Field(str),
    "host": Field(str),
    "backend": Field(CameraBackendKind),
    **SETTINGS_FIELDS,
    "cti": Field(pathlib.Path, None),
    "address": Field(str, None, check=_check_ip),
    "source": Field(SimSource, None),
    "scene_seed": Field(int, None, ge=0),
    "scene_frames": Field(int, None, ge=1, le=100_000),
}
PER_CAMERA_KEYS = ("name", "serial")  # unique to each camera: no default
DEFAULTS_SCHEMA = {k: v for k, v in CAMERA_SCHEMA.items() if k not in PER_CAMERA_KEYS}
HOST_SCHEMA = {
    "name": Field(str),
    "address": Field(str, check=_check_host_address),
    "volume": Field(pathlib.Path, None, check=_check_absolute),
}
TRIGGER_CONFIG_FIELDS = dataclass_fields(TriggerConfig)
TRIGGER_SCHEMA: dict[str, Field] = {
    "device": Field(TriggerDevice),
    "host": Field(str),
    "port": Field(str, None),
    "wire": Field(str, None, check=_check_endpoint),
    **TRIGGER_CONFIG_FIELDS,
}
STORAGE_SCHEMA = {
    "volume": Field(pathlib.Path, check=_check_absolute),
    "mode": Field(StorageMode, StorageMode.RECORD),
    "encoding": Field(Encoding, Encoding.JPEG),
    "jpeg_quality": Field(int, 90, ge=1, le=100),
}
ENDPOINTS_SCHEMA = {
    key: Field(str, check=_check_endpoint) for key in ("control", "telemetry", "pose_stream")
}
SYNC_SCHEMA = dataclass_fields(SyncSettings)
TOP_LEVEL_KEYS = (
    "calibration", "defaults", "host", "camera", "trigger", "storage", "endpoints", "sync",
)  # fmt: skip
REQUIRED_TABLES = ("host", "camera", "trigger", "storage", "endpoints")


def _array_of_tables(document: Mapping[str, Any], key: str, where: str) -> list[Mapping[str, Any]]:
    value = document[key]
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(
            f"{where}: key {key!r} must be an array of tables ([[{key}]]), got {describe(value)}"
        )
    if not value:
        raise ConfigError(f"{where}: needs at least one [[{key}]] table")
    return value


_T = TypeVar("_T")


def _with_settings_errors(where: str, build: Callable[[], _T]) -> _T:
    """Run ``build()``; a dataclass's own range check gets the file and table prefixed."""
    try:
        return build()
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _labelled(where: str, table: Mapping[str, Any]) -> str:
    """``where`` followed by the table's name, where it has a usable one."""
    name = table.get("name")
    return f"{where} {name!r}" if isinstance(name, str) and name.strip() else where


def _parse_hosts(document: Mapping[str, Any], file: str) -> tuple[RigHost, ...]:
    hosts: list[RigHost] = []
    for i, table in enumerate(_array_of_tables(document, "host", file)):
        where = _labelled(f"{file}: host[{i}]", table)
        values = parse_table(table, HOST_SCHEMA, where)
        if any(h.name == values["name"] for h in hosts):
            raise ConfigError(f"{where}: host name {values['name']!r} appears twice")
        hosts.append(RigHost(**values))
    return tuple(hosts)


def _check_host(host: str, hosts: tuple[RigHost, ...], where: str) -> None:
    if host not in {h.name for h in hosts}:
        known = ", ".join(repr(h.name) for h in hosts)
        raise ConfigError(f"{where}: host {host!r} is not declared in a [[host]] table (hosts: {known})")


def _parse_defaults(document: Mapping[str, Any], file: str) -> dict[str, Any]:
    if "defaults" not in document:
        return {}
    defaults = require_table(document["defaults"], f"{file}: [defaults]")
    for key in defaults:
        if key != "camera":
            raise unknown_key_error(key, ["camera"], f"{file}: [defaults]")
    where = f"{file}: [defaults.camera]"
    table = require_table(defaults.get("camera", {}), where)
    for key in table:
        if key in PER_CAMERA_KEYS:
            raise ConfigError(f"{where}: key {key!r} cannot have a default (it is unique to each camera)")
        if key not in DEFAULTS_SCHEMA:
            raise unknown_key_error(key, DEFAULTS_SCHEMA, where)
    values = {key: parse_value(key, value, DEFAULTS_SCHEMA[key], where) for key, value in table.items()}
    # Range-check the defaults here, so that a bad one is reported where it is written.
    _with_settings_errors(
        where, lambda: CameraSettings(**{k: v for k, v in values.items() if k in SETTINGS_FIELDS})
    )
    return values


def _parse_camera(table: Mapping[str, Any], defaults: Mapping[str, Any], where: str) -> RigCamera:
    where = _labelled(where, table)
    backend = defaults.get("backend")
    if "backend" in table:
        backend = parse_value("backend", table["backend"], CAMERA_SCHEMA["backend"], where)
    if backend is None:
        raise ConfigError(f"{where}: missing key 'backend' (set it here or in [defaults.camera])")
    for key, owner in BACKEND_ONLY_KEYS.items():
        if key in table and owner is not backend:
            raise ConfigError(
                f"{where}: key {key!r} applies to backend {owner.value!r} only, "
                f"this camera uses {backend.value!r}"
            )
    inherited = {k: v for k, v in defaults.items() if BACKEND_ONLY_KEYS.get(k, backend) is backend}
    values = parse_table(table, CAMERA_SCHEMA, where, inherited=inherited)
    settings = _with_settings_errors(
        where, lambda: CameraSettings(**{k: values[k] for k in SETTINGS_FIELDS})
    )
    return RigCamera(
        name=values["name"],
        serial=values["serial"],
        host=values["host"],
        backend=values["backend"],
        settings=settings,
        cti=values["cti"],
        address=values["address"],
        **{k: default if values[k] is None else values[k] for k, default in SIM_DEFAULTS.items()}
        if backend is CameraBackendKind.SIM
        else {},
    )


def _parse_cameras(
    document: Mapping[str, Any], file: str, hosts: tuple[RigHost, ...]
) -> tuple[RigCamera, ...]:
    defaults = _parse_defaults(document, file)
    cameras: list[RigCamera] = []
    first_of: dict[tuple[str, str], str] = {}  # ("name" | "serial", value) -> where first seen
    for i, table in enumerate(_array_of_tables(document, "camera", file)):
        cam = _parse_camera(table, defaults, f"{file}: camera[{i}]")
        where = f"{file}: camera[{i}] {cam.name!r}"
        _check_host(cam.host, hosts, where)
        for key in ("name", "serial"):
            value = getattr(cam, key)
            if (key, value) in first_of:
                raise ConfigError(f"{where}: {key} {value!r} is already used by {first_of[key, value]}")
            first_of[key, value] = f"camera[{i}] {cam.name!r}"
        cameras.append(cam)
    return tuple(cameras)


def _parse_trigger(
    document: Mapping[str, Any], file: str, hosts: tuple[RigHost, ...]
) -> TriggerSettings:
    where = f"{file}: [trigger]"
    values = parse_table(require_table(document["trigger"], where), TRIGGER_SCHEMA, where)
    if values["port"] is None and values["device"] is not TriggerDevice.SIM:
        raise ConfigError(f"{where}: missing key 'port' (required for device {values['device'].value!r})")
    _check_host(values["host"], hosts, where)
    config = _with_settings_errors(
        where, lambda: TriggerConfig(**{k: values[k] for k in TRIGGER_CONFIG_FIELDS})
    )
    return TriggerSettings(values["device"], values["host"], values["port"], config, values["wire"])


def _parse_storage(document: Mapping[str, Any], file: str) -> StorageSettings:
    where = f"{file}: [storage]"
    table = require_table(document["storage"], where)
    values = parse_table(table, STORAGE_SCHEMA, where)
    if "jpeg_quality" in table and values["encoding"] is not Encoding.JPEG:
        raise ConfigError(
            f"{where}: key 'jpeg_quality' applies to encoding 'jpeg' only, "
            f"this rig stores {values['encoding'].value!r}"
        )
    return StorageSettings(**values)


def _endpoint_identity(address: str) -> tuple[str, str]:
    """(host or ipc path, port or '') of a checked endpoint."""
    if address.startswith("ipc://"):
        return address, ""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    return host, port


def _parse_endpoints(document: Mapping[str, Any], file: str) -> Endpoints:
    where = f"{file}: [endpoints]"
    values = parse_table(require_table(document["endpoints"], where), ENDPOINTS_SCHEMA, where)
    # Two sockets cannot share an address: the second bind fails at start-up, on the
    # global server, long after the rig file was accepted. A tcp port on "*" is every
    # interface, so it clashes with the same port on any host.
    seen: dict[tuple[str, str], str] = {}
    for key, address in values.items():
        host, port = _endpoint_identity(address)
        for (other_host, other_port), other_key in seen.items():
            same_port = port and port == other_port and "*" in (host, other_host)
            if (host, port) == (other_host, other_port) or same_port:
                raise ConfigError(
                    f"{where}: key {key!r}: address {address!r} is already used by "
                    f"{other_key!r} ({values[other_key]!r}); every endpoint needs its own"
                )
        seen[host, port] = key
    return Endpoints(**values)


def _parse_sync(document: Mapping[str, Any], file: str) -> SyncSettings:
    """The optional ``[sync]`` table: thresholds of sync health (every key has a default)."""
    where = f"{file}: [sync]"
    if "sync" not in document:
        return SyncSettings()
    values = parse_table(require_table(document["sync"], where), SYNC_SCHEMA, where)
    return _with_settings_errors(where, lambda: SyncSettings(**values))


def _table_label(key: str) -> str:
    return f"[[{key}]]" if key in ("host", "camera") else f"[{key}]"


def parse_rig(document: Mapping[str, Any], path: str | os.PathLike[str]) -> RigFile:
    """A :class:`RigFile` from an already-read TOML document (``path`` names it in errors)."""
    file = os.fspath(path)
    for key in document:
        if key not in TOP_LEVEL_KEYS:
            raise unknown_key_error(key, TOP_LEVEL_KEYS, f"{file}: top level")
    for key in REQUIRED_TABLES:
        if key not in document:
            raise ConfigError(f"{file}: missing {_table_label(key)}")
    hosts = _parse_hosts(document, file)
    cameras = _parse_cameras(document, file, hosts)
    trigger = _parse_trigger(document, file, hosts)
    storage = _parse_storage(document, file)
    endpoints = _parse_endpoints(document, file)
    calibration = None
    if "calibration" in document:
        where = f"{file}: top level"
        relative = parse_value("calibration", document["calibration"], Field(pathlib.Path), where)
        calibration = pathlib.Path(file).parent / relative  # an absolute path stays as it is
    sync = _parse_sync(document, file)
    return RigFile(pathlib.Path(file), cameras, hosts, trigger, storage, endpoints, calibration, sync)


def load_rig_file(path: str | os.PathLike[str]) -> RigFile:
    """Read and validate a rig file; every problem is a :class:`ConfigError` naming the file."""
    return parse_rig(read_toml(path, "rig file", ConfigError), path)
