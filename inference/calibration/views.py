"""Board views on disk: one folder per camera, one image per view, same file stem = same instant.

    VIEWS/
      cam_1/0001.png  0002.png ...
      cam_2/0001.png  0002.png ...

A view is identified by its file stem: ``cam_1/0007.png`` and ``cam_2/0007.jpg`` are the
same board at the same trigger index. A camera with no folder simply has no views (the
camera graph then names it); a folder that names no camera is an error (a typo). Boards
are detected in a thread pool (OpenCV releases the GIL).
"""

from __future__ import annotations

import os
import pathlib
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
from tqdm import tqdm

from inference.calibration.board import Board, Detection
from inference.calibration.observations import ObservationSet
from inference.geometry import Camera

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")


def image_files(folder: pathlib.Path) -> list[pathlib.Path]:
    """The image files of ``folder``, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _detect_file(path: pathlib.Path, camera: Camera, board: Board) -> Detection | None:
    image = cv2.imread(os.fspath(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: not a readable image file")
    size = (image.shape[1], image.shape[0])
    if size != tuple(camera.size):
        raise ValueError(
            f"{path}: image is {size[0]}x{size[1]}, expected {camera.size[0]}x{camera.size[1]} "
            f"(the calibrated size of camera {camera.name!r})"
        )
    return board.detect(image)


def load_view_folder(
    folder: str | os.PathLike[str],
    cameras: Sequence[Camera],
    board: Board,
    *,
    workers: int | None = None,
    progress: bool = False,
) -> ObservationSet:
    """Detect ``board`` in every image of ``folder`` (layout above) for ``cameras``."""
    root = pathlib.Path(folder)
    if not root.is_dir():
        raise ValueError(f"{root}: no such folder of board views")
    by_name = {c.name: c for c in cameras}
    subfolders = sorted(p for p in root.iterdir() if p.is_dir())
    unknown = [p.name for p in subfolders if p.name not in by_name]
    if unknown:
        shown = ", ".join(map(repr, list(by_name)[:6])) + (" ..." if len(by_name) > 6 else "")
        raise ValueError(
            f"{root}: folder(s) {', '.join(map(repr, unknown))} name no camera of the calibration "
            f"(expected one folder per camera: {shown})"
        )
    if not subfolders:
        loose = image_files(root)
        what = f"{len(loose)} loose image(s)" if loose else "nothing"
        raise ValueError(
            f"{root}: holds {what}; expected one folder of images per camera (e.g. {root}/{next(iter(by_name))}/0001.png)"
        )
    jobs: list[tuple[str, str, pathlib.Path]] = []
    for sub in subfolders:
        files = image_files(sub)
        stems = [f.stem for f in files]
        if len(set(stems)) != len(stems):
            twice = sorted({s for s in stems if stems.count(s) > 1})
            raise ValueError(
                f"{sub}: view(s) {', '.join(map(repr, twice))} appear twice (one image per view and camera)"
            )
        jobs += [(sub.name, f.stem, f) for f in files]
    if not jobs:
        raise ValueError(f"{root}: the camera folders hold no images ({', '.join(IMAGE_SUFFIXES)})")
    detections: dict[str, dict[str, Detection | None]] = {name: {} for name in by_name}
    workers = workers or max(1, min(8, os.cpu_count() or 1))
    bar = tqdm(
        total=len(jobs),
        desc="detecting boards",
        unit="image",
        file=sys.stderr,
        disable=not (progress and sys.stderr.isatty()),
    )
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [
            (cam, stem, pool.submit(_detect_file, path, by_name[cam], board))
            for cam, stem, path in jobs
        ]
        try:
            for cam, stem, future in futures:
                detections[cam][stem] = future.result()
                bar.update()
        finally:
            bar.close()
            for _, _, future in futures:
                future.cancel()
    return ObservationSet.from_mapping([c.name for c in cameras], detections)


def video_frames(path: str | os.PathLike[str], step: int) -> list[tuple[str, np.ndarray]]:
    """(name, grey frame) of every ``step``-th frame of a video file."""
    if step < 1:
        raise ValueError(f"video frame step must be >= 1, got {step}")
    capture = cv2.VideoCapture(os.fspath(path))
    if not capture.isOpened():
        raise ValueError(f"{os.fspath(path)}: not a readable video file")
    frames = []
    index = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % step == 0:
                grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
                frames.append((f"{os.path.basename(os.fspath(path))}#{index}", grey))
            index += 1
    finally:
        capture.release()
    if not frames:
        raise ValueError(f"{os.fspath(path)}: the video has no frames")
    return frames
