"""A rig: the ordered set of named, calibrated cameras of a studio."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from inference.geometry.camera import Camera


class Rig:
    """Cameras in a fixed order; identity by name.

    The order is the calibration file's order and is never re-sorted: view axis ``V``
    of every array in the geometry package follows it.
    """

    def __init__(self, cameras: Iterable[Camera]) -> None:
        self._cameras: tuple[Camera, ...] = tuple(cameras)
        if not self._cameras:
            raise ValueError("a rig needs at least one camera, got none")
        self._index: dict[str, int] = {}
        for i, cam in enumerate(self._cameras):
            if not isinstance(cam, Camera):
                raise TypeError(f"rig entry {i} is a {type(cam).__name__}, expected Camera")
            if cam.name in self._index:
                raise ValueError(f"camera name {cam.name!r} appears twice in the rig")
            self._index[cam.name] = i
        self._extrinsics = np.stack([c.extrinsics for c in self._cameras])
        self._extrinsics.setflags(write=False)

    # -- file I/O -----------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Rig:
        """Load a calibration TOML (this project's, aniposelib's or Pose2Sim's layout)."""
        from inference.geometry.calibration_file import load_calibration

        return cls(load_calibration(path))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the calibration TOML of DESIGN.md, cameras in rig order."""
        from inference.geometry.calibration_file import save_calibration

        save_calibration(self._cameras, path)

    # -- container ----------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self._cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            return self._cameras[self.index_of(key)]
        return self._cameras[key]

    def __repr__(self) -> str:
        return f"Rig({len(self)} cameras: {', '.join(self.names[:4])}{', ...' if len(self) > 4 else ''})"

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self._cameras

    @property
    def names(self) -> list[str]:
        return [c.name for c in self._cameras]

    def index_of(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(
                f"no camera named {name!r} in the rig; it has {', '.join(map(repr, self.names))}"
            ) from None

    def indices_of(self, names: Sequence[str]) -> np.ndarray:
        """Rig indices of ``names``; raises ``ValueError`` naming every unknown one."""
        unknown = [str(n) for n in names if str(n) not in self._index]
        if unknown:
            raise ValueError(
                f"unknown camera name(s) {', '.join(map(repr, unknown))}; "
                f"the calibration has {', '.join(map(repr, self.names))}"
            )
        return np.array([self._index[str(n)] for n in names], dtype=np.intp)

    def subset(self, names: Sequence[str]) -> Rig:
        """A rig of the named cameras, in the order given."""
        return Rig(self._cameras[i] for i in self.indices_of(names))

    # -- geometry -----------------------------------------------------------------------

    @property
    def extrinsics(self) -> np.ndarray:
        """(V, 3, 4) world-to-normalised-camera matrices [R | t]."""
        return self._extrinsics

    @property
    def focal_lengths(self) -> np.ndarray:
        """(V,) mean focal length of each camera in pixels."""
        return np.array([c.focal for c in self._cameras])

    @property
    def centers(self) -> np.ndarray:
        """(V, 3) optical centres in world coordinates."""
        return np.stack([c.center for c in self._cameras])

    def project(self, points3d: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (V, ..., 2) distorted pixels (NaN behind a camera)."""
        points3d = np.asarray(points3d, dtype=np.float64)
        if points3d.shape[-1:] != (3,):
            raise ValueError(f"points3d must have a last axis of 3, got shape {points3d.shape}")
        return np.stack([c.project(points3d) for c in self._cameras])

    def undistort(self, points2d: np.ndarray, view_axis: int = 0) -> np.ndarray:
        """Distorted pixels with a view axis of length V -> undistorted normalised coordinates."""
        points2d = np.asarray(points2d, dtype=np.float64)
        if points2d.shape[-1:] != (2,):
            raise ValueError(f"points2d must have a last axis of 2, got shape {points2d.shape}")
        moved = np.moveaxis(points2d, view_axis, 0)
        if moved.shape[0] != len(self):
            raise ValueError(
                f"points2d has {moved.shape[0]} views on axis {view_axis}, the rig has {len(self)} cameras"
            )
        out = np.stack([c.undistort(p) for c, p in zip(self._cameras, moved, strict=True)])
        return np.moveaxis(out, 0, view_axis)
