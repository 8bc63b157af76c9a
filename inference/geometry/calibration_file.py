"""Calibration files: TOML, one table per camera (docs/architecture.md, docs/geometry.md).

The layout aniposelib and Pose2Sim write, so their files load as they are::

    [cam_1]
    name = "cam_1"                      # identity; the table key where absent
    size = [1280, 1024]                 # width, height (floats allowed if whole)
    matrix = [[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]
    distortions = [-0.11, 0.04, 0.0, 0.0]   # pinhole k1 k2 p1 p2 [k3]; fisheye k1..k4
    rotation = [0.1, 0.2, 0.3]          # Rodrigues, world to camera
    translation = [0.0, 0.0, 2.0]       # world to camera, metres
    fisheye = false                     # missing means false

    [metadata]                          # optional, not a camera
    error = 0.3

Camera order is the file's order and is never re-sorted (aniposelib sorts table keys as
text, putting ``cam_10`` before ``cam_2``). Every malformed file raises ``ValueError``
naming the file, the camera and the key: a :class:`CalibrationError` (a ``ValueError``).
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Iterable, Mapping
from typing import Any

from inference.geometry.atomic_write import write_text_atomic
from inference.geometry.camera import (
    FISHEYE_DISTORTION_SIZE,
    MAX_MAGNITUDE,
    PINHOLE_DISTORTION_SIZES,
    Camera,
)
from inference.geometry.toml_file import read_toml
from inference.geometry.toml_format import format_key, format_value

METADATA_TABLE = "metadata"
CAMERA_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation", "fisheye")
REQUIRED_KEYS = ("size", "matrix", "distortions", "rotation", "translation")


class CalibrationError(ValueError):
    """A calibration file that cannot be used; the message names the file, camera and key."""


class _CameraTableError(ValueError):
    """A problem inside one camera table; the loader adds the file and camera."""


def _kind(value: object) -> str:
    """The TOML type of ``value`` with an article, for error messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _number(value: object, key: str, position: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _CameraTableError(f"key {key!r} must hold numbers, got {_kind(value)} at {position}")
    if isinstance(value, float) and not math.isfinite(value):
        raise _CameraTableError(f"key {key!r} must hold finite numbers, got {value!r} at {position}")
    if abs(value) > MAX_MAGNITUDE:  # compared exactly: a huge int never goes through float()
        shown = f"{value:g}" if isinstance(value, float) else f"an integer of {len(str(abs(value)))} digits"
        raise _CameraTableError(
            f"key {key!r} holds {shown} at {position}, beyond any real calibration "
            f"(at most {MAX_MAGNITUDE:g} in magnitude)"
        )
    return float(value)


def _vector(value: object, key: str, sizes: tuple[int, ...], what: str) -> list[float]:
    """A flat array of numbers whose length is one of ``sizes``."""
    expected = " or ".join(map(str, sizes))
    if not isinstance(value, list):
        raise _CameraTableError(f"key {key!r} must be {expected} numbers ({what}), got {_kind(value)}")
    if len(value) not in sizes:
        raise _CameraTableError(f"key {key!r} must be {expected} numbers ({what}), got {len(value)}")
    return [_number(v, key, f"[{i}]") for i, v in enumerate(value)]


def _matrix(value: object) -> list[list[float]]:
    key = "matrix"
    prefix = f"key {key!r} must be a 3x3 array of numbers, got"
    if not isinstance(value, list):
        raise _CameraTableError(f"{prefix} {_kind(value)}")
    if len(value) != 3:
        raise _CameraTableError(f"{prefix} {len(value)} rows")
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise _CameraTableError(f"{prefix} {_kind(row)} as row {i}")
        if len(row) != 3:
            raise _CameraTableError(f"{prefix} {len(row)} numbers in row {i}")
        rows.append([_number(v, key, f"[{i}][{j}]") for j, v in enumerate(row)])
    # Only [[fx, s, cx], [0, fy, cy], [0, 0, 1]] is a camera matrix: projection reads the
    # upper triangle alone, so anything else (a transposed matrix above all) would load
    # and silently triangulate nothing.
    if rows[2] != [0.0, 0.0, 1.0] or rows[1][0] != 0.0:
        hint = " (it looks transposed)" if rows[0][1:] == [0.0, 0.0] and rows[2][2] == 1.0 else ""
        raise _CameraTableError(
            f"key {key!r} is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: "
            f"got rows {rows[1]} and {rows[2]}{hint}"
        )
    return rows


def _size(value: object) -> tuple[int, int]:
    prefix = "key 'size' must be [width, height] in whole pixels > 0, got"
    if not isinstance(value, list) or len(value) != 2:
        got = f"{len(value)} numbers" if isinstance(value, list) else _kind(value)
        raise _CameraTableError(f"{prefix} {got}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _CameraTableError(f"{prefix} {_kind(v)}")
        _number(v, "size", f"[{i}]")  # finite and of sane magnitude
        if v <= 0 or v != int(v):
            raise _CameraTableError(f"{prefix} {v!r}")
        out.append(int(v))
    return out[0], out[1]


def _camera_name(table_key: str, table: Mapping[str, Any]) -> str:
    if "name" not in table:
        return table_key
    name = table["name"]
    if not isinstance(name, str) or not name.strip():
        raise _CameraTableError(f"key 'name' must be a non-empty string, got {_kind(name)}")
    return name


def _unknown_key_message(key: str) -> str:
    close = difflib.get_close_matches(key, CAMERA_KEYS, n=1)
    hint = f"did you mean {close[0]!r}?" if close else f"expected one of {', '.join(CAMERA_KEYS)}"
    return f"unknown key {key!r} ({hint})"


def _parse_camera(name: str, table: Mapping[str, Any]) -> Camera:
    for key in table:
        if key not in CAMERA_KEYS:
            raise _CameraTableError(_unknown_key_message(key))
    for key in REQUIRED_KEYS:
        if key not in table:
            raise _CameraTableError(f"missing key {key!r}")
    fisheye = table.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise _CameraTableError(f"key 'fisheye' must be true or false, got {_kind(fisheye)}")
    if fisheye:
        sizes, model = (FISHEYE_DISTORTION_SIZE,), "fisheye k1 k2 k3 k4"
    else:
        sizes, model = PINHOLE_DISTORTION_SIZES, "pinhole k1 k2 p1 p2 [k3]"
    return Camera(
        name=name,
        size=_size(table["size"]),
        matrix=_matrix(table["matrix"]),
        distortion=_vector(table["distortions"], "distortions", sizes, model),
        rvec=_vector(table["rotation"], "rotation", (3,), "a Rodrigues vector"),
        tvec=_vector(table["translation"], "translation", (3,), "metres"),
        fisheye=fisheye,
    )


def load_calibration_with_metadata(
    path: str | os.PathLike[str],
) -> tuple[list[Camera], dict[str, Any]]:
    """(cameras in file order, the ``[metadata]`` table or ``{}``) of a calibration TOML."""
    where = os.fspath(path)
    document = read_toml(path, "calibration file", CalibrationError)
    metadata = document.get(METADATA_TABLE, {})
    if not isinstance(metadata, dict):
        raise CalibrationError(f"{where}: key {METADATA_TABLE!r} must be a table, got {_kind(metadata)}")
    cameras: list[Camera] = []
    table_of: dict[str, str] = {}
    for table_key, table in document.items():
        if table_key == METADATA_TABLE:
            continue
        if not isinstance(table, dict):
            raise CalibrationError(
                f"{where}: top-level key {table_key!r} must be a camera table, got {_kind(table)}"
            )
        label = table_key
        try:
            label = _camera_name(table_key, table)
            if label == METADATA_TABLE:
                raise _CameraTableError(
                    f"a camera may not be named {METADATA_TABLE!r}: that table holds metadata"
                )
            camera = _parse_camera(label, table)
        except _CameraTableError as exc:
            raise CalibrationError(f"{where}: camera {label!r}: {exc}") from None
        except ValueError as exc:  # Camera's own checks already name the camera
            raise CalibrationError(f"{where}: {exc}") from None
        if label in table_of:
            raise CalibrationError(
                f"{where}: camera {label!r}: name appears twice (tables {table_of[label]!r} "
                f"and {table_key!r})"
            )
        table_of[label] = table_key
        cameras.append(camera)
    if not cameras:
        raise CalibrationError(f"{where}: no camera tables (a calibration needs at least one camera)")
    return cameras, metadata


def load_calibration(path: str | os.PathLike[str]) -> list[Camera]:
    """Cameras of a calibration TOML (this project's, aniposelib's or Pose2Sim's), in file order."""
    return load_calibration_with_metadata(path)[0]


def format_calibration(cameras: Iterable[Camera], metadata: Mapping[str, Any] | None = None) -> str:
    """The TOML text of a calibration file; tables keyed by camera name, in the order given."""
    blocks: list[str] = []
    seen: set[str] = set()
    for cam in cameras:
        if cam.name in seen:
            raise ValueError(f"camera name {cam.name!r} appears twice; names must be unique")
        if cam.name == METADATA_TABLE:
            raise ValueError(f"a camera may not be named {METADATA_TABLE!r}: that table holds metadata")
        seen.add(cam.name)
        fields = {
            "name": cam.name,
            "size": list(cam.size),
            "matrix": cam.matrix.tolist(),
            "distortions": cam.distortion.tolist(),
            "rotation": cam.rvec.tolist(),
            "translation": cam.tvec.tolist(),
            "fisheye": cam.fisheye,
        }
        lines = [f"[{format_key(cam.name)}]"]
        lines += [f"{key} = {format_value(value, where=key)}" for key, value in fields.items()]
        blocks.append("\n".join(lines))
    if not blocks:
        raise ValueError("a calibration needs at least one camera, got none")
    if metadata:
        lines = [f"[{METADATA_TABLE}]"]
        lines += [
            f"{format_key(key)} = {format_value(value, where=f'metadata key {key!r}')}"
            for key, value in metadata.items()
        ]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n"


def save_calibration(
    cameras: Iterable[Camera],
    path: str | os.PathLike[str],
    metadata: Mapping[str, Any] | None = None,
) -> None:
    """Write a calibration TOML; replaces ``path`` atomically (a reader never sees half a file).

    Only a regular file is ever replaced, and the written file keeps the usual mode
    (see :mod:`inference.geometry.atomic_write`); failures are ``OutputPathError``.
    """
    write_text_atomic(path, format_calibration(cameras, metadata))
