"""The poses of a run: one table in memory, NPZ on disk, anipose's ``pose-3d`` CSV.

:class:`PoseTable` has one row per trigger index and an animal axis ``A``:
``points3d`` (F, A, J, 3) metres in the calibration's frame (NaN where no point),
``n_views`` (F, A, J) the views that support each point, ``confidence`` (F, A, J) the
lowest detection confidence among them (anipose's ``_score``), ``reprojection_error``
(F, A, J) their mean distance in pixels, ``trigger_index`` (F,). ``info`` says what
made it (session, model, calibration, settings, shard) as JSON in the NPZ.
"""

from __future__ import annotations

import csv
import json
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from inference.geometry.atomic_write import atomic_write
from inference.geometry.skeleton import MACAQUE

POSES_FORMAT = "oms-poses"
POSES_FORMAT_VERSION = 1
ARRAY_KEYS = ("trigger_index", "points3d", "n_views", "confidence", "reprojection_error")


class PosesFileError(ValueError):
    """A poses NPZ that is not what this module writes; the message names the file."""


@dataclass(frozen=True, eq=False)
class PoseTable:
    trigger_index: np.ndarray  # (F,) int64
    points3d: np.ndarray  # (F, A, J, 3) float64
    n_views: np.ndarray  # (F, A, J) int16
    confidence: np.ndarray  # (F, A, J) float64
    reprojection_error: np.ndarray  # (F, A, J) float64
    landmarks: tuple[str, ...] = MACAQUE.landmarks
    camera_names: tuple[str, ...] = ()
    info: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.trigger_index.shape[0])

    @property
    def n_animals(self) -> int:
        return int(self.points3d.shape[1])

    @classmethod
    def empty(
        cls, n_animals: int, landmarks: Sequence[str], camera_names: Sequence[str], info: dict
    ) -> PoseTable:
        j = len(landmarks)
        return cls(
            np.zeros(0, np.int64), np.zeros((0, n_animals, j, 3)), np.zeros((0, n_animals, j), np.int16),
            np.zeros((0, n_animals, j)), np.zeros((0, n_animals, j)), tuple(landmarks), tuple(camera_names), dict(info),
        )  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        return {key: getattr(self, key) for key in ARRAY_KEYS}


def concatenate(tables: Sequence[PoseTable], info: dict) -> PoseTable:
    """Tables of disjoint trigger indices as one, sorted by trigger index."""
    first = tables[0]
    index = np.concatenate([t.trigger_index for t in tables])
    order = np.argsort(index, kind="stable")
    if len(np.unique(index)) != len(index):
        raise ValueError("pose tables overlap: a trigger index appears in more than one")
    joined = {key: np.concatenate([getattr(t, key) for t in tables])[order] for key in ARRAY_KEYS}
    return PoseTable(
        **joined, landmarks=first.landmarks, camera_names=first.camera_names, info=dict(info)
    )


def save_npz(table: PoseTable, path: pathlib.Path) -> None:
    """Write ``path`` whole (temporary file, then rename)."""
    header = {"format": POSES_FORMAT, "format_version": POSES_FORMAT_VERSION, **table.info}
    with atomic_write(path) as f:
        np.savez(
            f, **table.arrays(), landmark_names=np.array(table.landmarks), camera_names=np.array(table.camera_names),
            info=np.array(json.dumps(header, sort_keys=True)),
        )  # fmt: skip


def load_npz(path: pathlib.Path) -> PoseTable:
    """A poses NPZ written by :func:`save_npz`; PosesFileError naming the file otherwise."""
    path = pathlib.Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [
                k
                for k in (*ARRAY_KEYS, "info", "landmark_names", "camera_names")
                if k not in data.files
            ]
            if missing:
                raise PosesFileError(f"{path}: not an oms poses file (no {', '.join(missing)})")
            info = json.loads(str(data["info"]))
            arrays = {k: data[k] for k in ARRAY_KEYS}
            landmarks = tuple(str(s) for s in data["landmark_names"])
            cameras = tuple(str(s) for s in data["camera_names"])
    except (OSError, ValueError) as exc:
        if isinstance(exc, PosesFileError):
            raise
        raise PosesFileError(f"{path}: not a readable poses NPZ ({exc})") from None
    if info.get("format") != POSES_FORMAT or info.get("format_version") != POSES_FORMAT_VERSION:
        raise PosesFileError(
            f"{path}: format {info.get('format')!r} version {info.get('format_version')!r}, "
            f"expected {POSES_FORMAT!r} version {POSES_FORMAT_VERSION}"
        )
    info = {k: v for k, v in info.items() if k not in ("format", "format_version")}
    return PoseTable(**arrays, landmarks=landmarks, camera_names=cameras, info=info)


# -- anipose pose-3d CSV -------------------------------------------------------------------


def anipose_columns(landmarks: Sequence[str]) -> list[str]:
    """The columns of anipose's ``triangulate`` output, in its order."""
    columns = []
    for name in landmarks:
        columns += [
            f"{name}_x",
            f"{name}_y",
            f"{name}_z",
            f"{name}_error",
            f"{name}_ncams",
            f"{name}_score",
        ]
    columns += [f"M_{i}{j}" for i in range(3) for j in range(3)]
    columns += [f"center_{i}" for i in range(3)]
    return [*columns, "fnum"]


def csv_paths(path: pathlib.Path, n_animals: int) -> list[pathlib.Path]:
    """``path`` itself for one animal; ``STEM.animalA.csv`` beside it for several."""
    path = pathlib.Path(path)
    if n_animals == 1:
        return [path]
    return [
        path.with_name(f"{path.stem}.animal{a}{path.suffix or '.csv'}") for a in range(n_animals)
    ]


def _cell(value: float) -> str:
    return "" if not np.isfinite(value) else repr(float(value))


def write_anipose_csv(table: PoseTable, path: pathlib.Path) -> list[pathlib.Path]:
    """One CSV per animal in anipose's ``pose-3d`` layout; returns the paths written.

    As anipose writes it: a point seen by fewer than 2 views has empty (NaN) ``_x/_y/_z``,
    ``_error``, ``_ncams`` and ``_score``; ``M`` (3x3, row-major) and ``center`` are the
    alignment anipose applies after triangulation, here the identity and zeros (the
    calibration's own frame); ``fnum`` is the trigger index (the video frame number of a
    session exported with ``oms export --format video`` from trigger index 0).
    """
    paths = csv_paths(path, table.n_animals)
    columns = anipose_columns(table.landmarks)
    alignment = [repr(float(v)) for v in np.eye(3).ravel()] + ["0.0"] * 3
    for a, out in enumerate(paths):
        seen = table.n_views[:, a] >= 2
        with atomic_write(out, binary=False) as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(columns)
            for row in range(table.n_frames):
                cells = []
                for j in range(len(table.landmarks)):
                    if seen[row, j]:
                        x, y, z = table.points3d[row, a, j]
                        cells += [
                            _cell(x),
                            _cell(y),
                            _cell(z),
                            _cell(table.reprojection_error[row, a, j]),
                            repr(float(table.n_views[row, a, j])),
                            _cell(table.confidence[row, a, j]),
                        ]
                    else:
                        cells += [""] * 6
                writer.writerow([*cells, *alignment, str(int(table.trigger_index[row]))])
    return paths
