"""Where the pipeline reads frames: one folder per camera, one image file per frame.

Layout: ``FRAMES/<camera name>/<frame index, 6 digits>.png`` (or ``.jpg``); the frame
index is the trigger index of the session. Any object with a ``frame(camera, index)``
method returning an (H, W) or (H, W, 3) uint8 array can stand in (tests render frames).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

SUFFIXES = (".png", ".jpg", ".jpeg")


class FrameReader(Protocol):
    def frame(self, camera: str, index: int) -> np.ndarray: ...


class FrameFolder:
    """Frames stored as ``root/<camera>/<index:06d>.<png|jpg>``; colour is returned RGB."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"frames folder {self.root} does not exist")

    def path(self, camera: str, index: int) -> Path:
        for suffix in SUFFIXES:
            path = self.root / camera / f"{int(index):06d}{suffix}"
            if path.is_file():
                return path
        raise ValueError(
            f"no frame {int(index)} of camera {camera!r}: expected "
            f"{self.root / camera / f'{int(index):06d}.png'}"
        )

    def indices(self, camera: str) -> list[int]:
        folder = self.root / camera
        if not folder.is_dir():
            raise ValueError(f"no folder for camera {camera!r} in {self.root}")
        return sorted(
            int(p.stem) for p in folder.iterdir() if p.suffix in SUFFIXES and p.stem.isdigit()
        )

    def frame(self, camera: str, index: int) -> np.ndarray:
        path = self.path(camera, index)
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None or image.dtype != np.uint8:
            raise ValueError(f"{path}: not an 8-bit image")
        if image.ndim == 3:
            image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB)
        return image


def write_frame(path: Path, image: np.ndarray) -> None:
    """Write an (H, W) grey or (H, W, 3) RGB uint8 image as PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), out):
        raise OSError(f"could not write {path}")


class FrameSequence:
    """One camera's frames at ``indices`` as a lazy sequence: read when indexed."""

    def __init__(self, reader: FrameReader, camera: str, indices: list[int]) -> None:
        self.reader, self.camera, self.indices = reader, camera, list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.reader.frame(self.camera, self.indices[i])
