"""What ``oms calibrate`` reads from the operator: image lists, existing calibrations, the
rig's intrinsics, and the marks files (pixel positions of named points per camera).

Every problem is a ``CommandError`` naming the file (and the table or key) at fault."""

from __future__ import annotations

import pathlib
import tomllib

import numpy as np

from acquisition.rigfile import load_rig_file
from global_server.cli.errors import CommandError
from inference.calibration.views import IMAGE_SUFFIXES, VIDEO_SUFFIXES
from inference.geometry import Camera
from inference.geometry.calibration_file import load_calibration_with_metadata

MARK_TABLES = ("origin", "x_axis", "xy_plane")


def expand_images(paths: list[pathlib.Path]) -> list[pathlib.Path]:
    """Image and video files, a folder standing for the ones it holds (sorted)."""
    out: list[pathlib.Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(
                f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES
            )
            if not found:
                raise CommandError(
                    f"{p}: folder holds no images or videos ({', '.join(IMAGE_SUFFIXES + VIDEO_SUFFIXES)})"
                )
            out += found
        elif not p.exists():
            raise CommandError(f"{p}: no such image file")
        else:
            out.append(p)
    return out


def existing_calibration(path: pathlib.Path) -> tuple[list[Camera], dict]:
    """The cameras and metadata of ``path``; none where it does not exist yet."""
    if not path.exists():
        return [], {}
    return load_calibration_with_metadata(path)


def rig_intrinsics(rig_path: pathlib.Path, intrinsics: pathlib.Path | None) -> list[Camera]:
    """The rig's cameras in rig order, from ``intrinsics`` or else the rig's calibration."""
    rig = load_rig_file(rig_path)
    names = [c.name for c in rig.cameras]
    source = intrinsics or rig.calibration
    if source is None:
        raise CommandError(
            f"{rig_path}: has no 'calibration' key; give the intrinsics with --intrinsics CAL.toml"
        )
    cameras, _ = load_calibration_with_metadata(source)
    by_name = {c.name: c for c in cameras}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise CommandError(
            f"{source}: no intrinsics for camera(s) {', '.join(map(repr, missing))} of {rig_path}; "
            "run 'oms calibrate intrinsics' for each of them first"
        )
    return [by_name[n] for n in names]


def _marks_document(path: pathlib.Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise CommandError(f"{path}: no such marks file") from None
    except tomllib.TOMLDecodeError as exc:
        raise CommandError(f"{path}: not a valid TOML file: {exc}") from None


def _pixel_table(path: pathlib.Path, name: str, table: object) -> dict[str, np.ndarray]:
    """One mark's table: camera = [u, v] pixels."""
    if not isinstance(table, dict):
        raise CommandError(
            f"{path}: missing table [{name}] (camera = [u, v] pixels in two or more cameras)"
        )
    pixels = {}
    for cam, uv in table.items():
        if not (
            isinstance(uv, list)
            and len(uv) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in uv)
        ):
            raise CommandError(f"{path}: [{name}] {cam} must be [u, v] pixels, got {uv!r}")
        pixels[cam] = np.array(uv, dtype=np.float64)
    return pixels


def axis_marks(path: pathlib.Path) -> dict[str, dict[str, np.ndarray]]:
    """The origin, x-axis and xy-plane marks: {table: {camera: (2,) pixels}}."""
    document = _marks_document(path)
    unknown = sorted(set(document) - set(MARK_TABLES))
    if unknown:
        raise CommandError(
            f"{path}: unknown table(s) {', '.join(map(repr, unknown))}; expected {', '.join(MARK_TABLES)}"
        )
    return {table: _pixel_table(path, table, document.get(table)) for table in MARK_TABLES}


def distance_marks(
    path: pathlib.Path,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    """Two marks [a] and [b] a known ``distance_m`` apart (the scale of an SfM solution)."""
    document = _marks_document(path)
    unknown = sorted(set(document) - {"distance_m", "a", "b"})
    if unknown:
        raise CommandError(
            f"{path}: unknown key(s) {', '.join(map(repr, unknown))}; expected distance_m, [a], [b]"
        )
    distance = document.get("distance_m")
    if isinstance(distance, bool) or not isinstance(distance, int | float) or not distance > 0:
        raise CommandError(
            f"{path}: key 'distance_m' must be a number of metres > 0, got {distance!r}"
        )
    return _pixel_table(path, "a", document.get("a")), _pixel_table(path, "b", document.get("b")), float(distance)
