"""View proposals: per keyframe the 3-4 views an annotator should label, as crops.

A view qualifies when the animal's centre lies in front of it and inside its frame with
a margin, and its foreground saw the animal (where centroids are known). Among those,
the nearest camera (the largest image of the animal) is taken first, then greedily the
camera whose viewing direction is furthest in angle from those chosen: spread optical
centres make the later triangulation well conditioned and the leave-one-out check strong.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from inference.dataset.frames import FrameReader, write_frame
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.model.crops import CropBox, crop_image

TASK_FORMAT = "oms-annotation-task"
TASK_VERSION = 1
TASK_FILE = "task.json"
BODY_EXTENT_M = 1.0  # the crop's side in the world at the centre: a macaque stretched out
MARGIN_FRACTION = 0.05


@dataclass(frozen=True)
class TaskImage:
    """One crop to annotate: ``frame`` of ``camera``, cut out by ``crop`` (frame pixels)
    and resized to ``size`` pixels; crop pixel p is frame pixel ``crop.to_frame(p, size)``.
    ``landmarks``: the landmarks asked for (a follow-up round's image; empty: all)."""

    id: int
    file: str
    frame: int
    camera: str
    crop: CropBox
    size: int
    landmarks: tuple[str, ...] = ()


def propose_views(
    centre: np.ndarray,
    rig: Rig,
    *,
    n_views: int = 4,
    seen: np.ndarray | None = None,
) -> list[str]:
    """Names of up to ``n_views`` cameras for a 3D ``centre`` (3,); ``seen`` (V,) bool
    marks the views whose foreground found the animal (None: all)."""
    if not 2 <= n_views <= len(rig):
        raise ValueError(f"n_views must be within 2..{len(rig)}, got {n_views!r}")
    centre = np.asarray(centre, dtype=np.float64)
    if centre.shape != (3,) or not np.all(np.isfinite(centre)):
        raise ValueError(f"centre must be a finite (3,) point, got {centre!r}")
    candidates = []
    for i, camera in enumerate(rig):
        if seen is not None and not seen[i]:
            continue
        if camera.world_to_camera(centre[None])[0, 2] <= 0:
            continue
        u, v = camera.project(centre[None])[0]
        w, h = camera.size
        mx, my = MARGIN_FRACTION * w, MARGIN_FRACTION * h
        if mx <= u < w - mx and my <= v < h - my:
            candidates.append(i)
    if not candidates:
        return []
    directions = rig.centers[candidates] - centre
    distance = np.linalg.norm(directions, axis=1)
    directions /= distance[:, None]
    chosen = [int(np.argmin(distance))]
    while len(chosen) < min(n_views, len(candidates)):
        cosines = directions @ directions[chosen].T  # (C, chosen)
        spread = np.arccos(np.clip(cosines, -1, 1)).min(axis=1)
        spread[chosen] = -1.0
        chosen.append(int(np.argmax(spread)))
    return [rig.names[candidates[c]] for c in chosen]


def proposed_view_truth(
    points3d: np.ndarray, truth2d: np.ndarray, visible: np.ndarray, rig: Rig,
    keyframes, n_views: int = 4,
) -> tuple[list[int], tuple[str, ...], np.ndarray]:
    """What perfect annotators would give for each keyframe's proposed views (simulations,
    where ground truth exists): (frame per image, camera per image, (N, J, 2) pixels, NaN
    where the landmark is hidden). ``points3d`` (F, J, 3) is the animal's landmarks,
    ``truth2d`` (F, V, J, 2) and ``visible`` (F, V, J) its projections and visibility."""
    frames, cameras, points = [], [], []
    for f in keyframes:
        for name in propose_views(points3d[f].mean(axis=0), rig, n_views=n_views):
            v = rig.index_of(name)
            frames.append(int(f))
            cameras.append(name)
            points.append(np.where(visible[f, v][:, None], truth2d[f, v], np.nan))
    return frames, tuple(cameras), np.array(points)


def crop_box_for(centre: np.ndarray, camera, extent_m: float = BODY_EXTENT_M) -> CropBox:
    """The square crop centred on the centre's projection, ``extent_m`` wide at its depth."""
    depth = float(camera.world_to_camera(np.asarray(centre, dtype=np.float64)[None])[0, 2])
    side = max(16, round(camera.focal * extent_m / depth))
    u, v = camera.project(np.asarray(centre, dtype=np.float64)[None])[0]
    return CropBox(int(np.floor(u + 0.5 - side / 2)), int(np.floor(v + 0.5 - side / 2)), side)


def write_annotation_task(
    directory: Path,
    keyframes: np.ndarray,
    centres: np.ndarray,
    rig: Rig,
    frames: FrameReader,
    *,
    n_views: int = 4,
    crop_size: int | None = None,
    seen: np.ndarray | None = None,
) -> list[TaskImage]:
    """Write crops ``images/<frame>_<camera>.png`` and ``task.json`` (crop transforms).

    ``keyframes`` (K,) frame indices, ``centres`` (K, 3) their 3D centres (NaN: skipped),
    ``seen`` (K, V) optional foreground flags; ``crop_size`` resizes every crop to that
    many pixels (None: keep the frame's resolution).
    """
    keyframes = np.asarray(keyframes, dtype=int)
    centres = np.asarray(centres, dtype=np.float64)
    if centres.shape != (len(keyframes), 3):
        raise ValueError(f"centres must be ({len(keyframes)}, 3), got {centres.shape}")
    crops = []
    for k, (frame, centre) in enumerate(zip(keyframes, centres, strict=True)):
        if not np.all(np.isfinite(centre)):
            continue
        names = propose_views(centre, rig, n_views=n_views, seen=None if seen is None else seen[k])
        crops += [(int(frame), name, crop_box_for(centre, rig[name]), ()) for name in names]
    return write_task(directory, crops, frames, crop_size=crop_size)


def write_task(
    directory: Path,
    crops: list[tuple[int, str, CropBox, tuple[str, ...]]],
    frames: FrameReader,
    *,
    crop_size: int | None = None,
    round_: int = 1,
) -> list[TaskImage]:
    """Write the crops (frame, camera, box, landmarks asked for) as an annotation task:
    ``images/<frame>_<camera>.png`` and ``task.json``; ``round_`` 1 for the proposals, 2
    and on for follow-up rounds."""
    directory = Path(directory)
    images: list[TaskImage] = []
    for frame, name, box, landmarks in crops:
        size = box.side if crop_size is None else int(crop_size)
        file = f"images/{int(frame):06d}_{name}.png"
        write_frame(directory / file, crop_image(frames.frame(name, int(frame)), box, size))
        images.append(TaskImage(len(images), file, int(frame), name, box, size, tuple(landmarks)))
    entries = []
    for im in images:
        entry = {**asdict(im), "crop": asdict(im.crop)}
        if im.landmarks:
            entry["landmarks"] = list(im.landmarks)
        else:
            del entry["landmarks"]
        entries.append(entry)
    task = {
        "format": TASK_FORMAT,
        "version": TASK_VERSION,
        "round": round_,
        "landmarks": list(MACAQUE.landmarks),
        "images": entries,
    }
    (directory / TASK_FILE).write_text(json.dumps(task, indent=1) + "\n")
    return images


def load_task(directory: Path) -> list[TaskImage]:
    """The images of an annotation task folder; errors name the file and the entry."""
    path = Path(directory) / TASK_FILE
    try:
        task = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no annotation task (expected {TASK_FILE})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(task, dict) or task.get("format") != TASK_FORMAT:
        raise ValueError(f"{path}: format must be {TASK_FORMAT!r}")
    if task.get("version") != TASK_VERSION:
        raise ValueError(f"{path}: version must be {TASK_VERSION}, got {task.get('version')!r}")
    images = []
    for i, entry in enumerate(task.get("images", [])):
        try:
            crop = entry["crop"]
            asked = tuple(str(name) for name in entry.get("landmarks", ()))
            images.append(
                TaskImage(
                    int(entry["id"]), str(entry["file"]), int(entry["frame"]), str(entry["camera"]),
                    CropBox(int(crop["x0"]), int(crop["y0"]), int(crop["side"])), int(entry["size"]),
                    asked,
                )
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: images[{i}] is malformed ({exc!r})") from None
        unknown = [name for name in asked if name not in MACAQUE.landmarks]
        if unknown:
            raise ValueError(f"{path}: images[{i}] asks for unknown landmark {unknown[0]!r}")
    return images
