"""Annotation import: COCO keypoints JSON and DeepLabCut CSV back to full-frame pixels.

Annotators label the crops of an annotation task (:mod:`.proposals`); each crop's
transform is recorded in the task, so every point maps back to the distorted pixels of
its camera's full frame, where verification and triangulation work. Errors name the
file and the row (COCO: the index in ``annotations``; DLC: the CSV line, 1-based).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

from inference.dataset.proposals import TaskImage
from inference.geometry.skeleton import MACAQUE

ANNOTATIONS_FORMAT = "oms-annotations"
ANNOTATIONS_VERSION = 1


@dataclass(frozen=True)
class Annotations:
    """``frames`` (N,) int, ``cameras`` (N,) camera names, ``points`` (N, 13, 2) float64
    full-frame distorted pixels, NaN where a landmark was not labelled; ``asked`` (N, 13)
    bool, the landmarks each image asked for (a follow-up crop asks for a few; None:
    every image asked for all), so that a landmark not asked for is not taken as hidden."""

    frames: np.ndarray
    cameras: tuple[str, ...]
    points: np.ndarray
    asked: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.asked is not None and np.shape(self.asked) != self.points.shape[:2]:
            raise ValueError(
                f"asked must be (images, landmarks) {self.points.shape[:2]}, got {np.shape(self.asked)}"
            )

    @property
    def asked_mask(self) -> np.ndarray:
        """(N, 13) the landmarks each image asked for (all where ``asked`` is None)."""
        if self.asked is None:
            return np.ones(self.points.shape[:2], dtype=bool)
        return np.asarray(self.asked, dtype=bool)

    def save(self, path: Path) -> None:
        rows = [
            {"frame": int(f), "camera": c, "points": [[None if np.isnan(v) else float(v) for v in p] for p in pts]}
            for f, c, pts in zip(self.frames, self.cameras, self.points, strict=True)
        ]  # fmt: skip
        for row, asked in zip(rows, self.asked_mask, strict=True):
            if not asked.all():  # a follow-up image: the landmarks it asked for, by name
                row["asked"] = [MACAQUE.landmarks[j] for j in np.flatnonzero(asked)]
        doc = {"format": ANNOTATIONS_FORMAT, "version": ANNOTATIONS_VERSION,
               "landmarks": list(MACAQUE.landmarks), "annotations": rows}  # fmt: skip
        Path(path).write_text(json.dumps(doc) + "\n")

    @classmethod
    def load(cls, path: Path) -> Annotations:
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"{path}: no such annotations file") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != ANNOTATIONS_FORMAT:
            raise ValueError(f"{path}: format must be {ANNOTATIONS_FORMAT!r}")
        if doc.get("version") != ANNOTATIONS_VERSION:
            raise ValueError(f"{path}: version must be {ANNOTATIONS_VERSION}")
        frames, cameras, points, asked = [], [], [], []
        for i, row in enumerate(doc.get("annotations", [])):
            try:
                pts = np.array(
                    [[np.nan if v is None else v for v in p] for p in row["points"]], float
                )
                if pts.shape != (MACAQUE.n_landmarks, 2):
                    raise ValueError(f"points must be 13 x 2, got {pts.shape}")
                names = row.get("asked", MACAQUE.landmarks)
                unknown = [n for n in names if n not in MACAQUE.landmarks]
                if unknown:
                    raise ValueError(f"asked names unknown landmark {unknown[0]!r}")
                frames.append(int(row["frame"]))
                cameras.append(str(row["camera"]))
                points.append(pts)
                asked.append(np.isin(MACAQUE.landmarks, names))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}: annotations[{i}] is malformed ({exc})") from None
        asked = np.array(asked, dtype=bool).reshape(-1, MACAQUE.n_landmarks)
        return cls(np.array(frames, dtype=int), tuple(cameras),
                   np.array(points).reshape(-1, MACAQUE.n_landmarks, 2),
                   None if asked.all() else asked)  # fmt: skip


def merge_annotations(parts: list[tuple[Annotations, str]]) -> Annotations:
    """One set from several annotation files (a first round and its follow-ups), in the
    order given; ``(annotations, source)`` pairs, ``source`` naming each in errors. An
    image (frame, camera) in two of them is an error: which one holds is not for us to say."""
    if not parts:
        raise ValueError("no annotations to merge")
    seen: dict[tuple[int, str], str] = {}
    for part, source in parts:
        for frame, camera in zip(part.frames, part.cameras, strict=True):
            key = (int(frame), camera)
            if key in seen:
                raise ValueError(
                    f"{source}: frame {key[0]} of camera {camera!r} is annotated in {seen[key]} too"
                )
            seen[key] = source
    asked = None
    if any(a.asked is not None for a, _ in parts):
        asked = np.concatenate([a.asked_mask for a, _ in parts]).reshape(-1, MACAQUE.n_landmarks)
    return Annotations(
        np.concatenate([a.frames for a, _ in parts]).astype(int),
        tuple(c for a, _ in parts for c in a.cameras),
        np.concatenate([a.points for a, _ in parts]).reshape(-1, MACAQUE.n_landmarks, 2),
        asked,
    )


def _to_frame(
    file: Path, row: str, image: TaskImage, crop_xy: np.ndarray, labelled: np.ndarray
) -> np.ndarray:
    """Crop points (13, 2) -> frame points; a labelled point outside the crop is an error."""
    lo, hi = -0.5, image.size - 0.5
    outside = labelled & np.any((crop_xy < lo) | (crop_xy >= hi), axis=1)
    if np.any(outside):
        j = int(np.flatnonzero(outside)[0])
        raise ValueError(
            f"{file}: {row}: {MACAQUE.landmarks[j]} at ({crop_xy[j, 0]:g}, {crop_xy[j, 1]:g}) "
            f"is outside the {image.size} x {image.size} crop of {image.file}"
        )
    out = image.crop.to_frame(crop_xy, image.size)
    out[~labelled] = np.nan
    return out


def _collect(entries: dict[int, tuple[TaskImage, np.ndarray]]) -> Annotations:
    ordered = [entries[k] for k in sorted(entries)]
    # a follow-up crop asked for its landmarks only; a first-round one (none listed) for all
    asked = np.array(
        [np.isin(MACAQUE.landmarks, im.landmarks) if im.landmarks else np.ones(MACAQUE.n_landmarks, bool)
         for im, _ in ordered], dtype=bool).reshape(-1, MACAQUE.n_landmarks)  # fmt: skip
    return Annotations(
        np.array([im.frame for im, _ in ordered], dtype=int),
        tuple(im.camera for im, _ in ordered),
        np.array([p for _, p in ordered], dtype=np.float64).reshape(-1, MACAQUE.n_landmarks, 2),
        None if asked.all() else asked,
    )


def _task_by_file(task: list[TaskImage]) -> dict[str, TaskImage]:
    return {PurePosixPath(im.file).name: im for im in task}


def import_coco(path: Path, task: list[TaskImage]) -> Annotations:
    """A COCO keypoints file whose images are the task's crops (matched by file name).

    ``categories[0].keypoints`` names the landmarks (any order, any subset of MACAQUE);
    a keypoint with visibility flag 0 is unlabelled. One annotation per image.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such COCO file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or not all(
        k in doc for k in ("images", "annotations", "categories")
    ):
        raise ValueError(f"{path}: a COCO keypoints file needs images, annotations and categories")
    try:
        names = list(doc["categories"][0]["keypoints"])
    except (IndexError, KeyError, TypeError):
        raise ValueError(f"{path}: categories[0].keypoints must list the landmark names") from None
    for name in names:
        if name not in MACAQUE.landmarks:
            raise ValueError(
                f"{path}: categories[0]: unknown landmark {name!r}; expected names of {', '.join(MACAQUE.landmarks)}"
            )
    columns = [MACAQUE.index(n) for n in names]
    by_file = _task_by_file(task)
    images: dict[object, TaskImage] = {}
    for i, entry in enumerate(doc["images"]):
        name = PurePosixPath(str(entry.get("file_name", ""))).name
        if name not in by_file:
            raise ValueError(
                f"{path}: images[{i}]: file {entry.get('file_name')!r} is not an image of the task"
            )
        images[entry.get("id")] = by_file[name]
    entries: dict[int, tuple[TaskImage, np.ndarray]] = {}
    for i, ann in enumerate(doc["annotations"]):
        row = f"annotations[{i}]"
        image = images.get(ann.get("image_id"))
        if image is None:
            raise ValueError(
                f"{path}: {row}: image_id {ann.get('image_id')!r} is not among the file's images"
            )
        if image.id in entries:
            raise ValueError(f"{path}: {row}: a second annotation of {image.file}")
        values = np.asarray(ann.get("keypoints", []), dtype=np.float64)
        if values.shape != (3 * len(names),):
            raise ValueError(
                f"{path}: {row}: keypoints must hold {3 * len(names)} numbers, got {values.size}"
            )
        triples = values.reshape(-1, 3)
        crop_xy = np.full((MACAQUE.n_landmarks, 2), np.nan)
        crop_xy[columns] = triples[:, :2]
        labelled = np.zeros(MACAQUE.n_landmarks, dtype=bool)
        labelled[columns] = triples[:, 2] > 0
        entries[image.id] = (image, _to_frame(path, row, image, crop_xy, labelled))
    return _collect(entries)


def import_dlc(path: Path, task: list[TaskImage]) -> Annotations:
    """A DeepLabCut ``CollectedData_*.csv`` (header rows scorer / bodyparts / coords; the
    image path in the first column, or split over the first three as DLC 2.2+ writes);
    an empty cell is an unlabelled landmark."""
    path = Path(path)
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such DeepLabCut file") from None
    if len(rows) < 3 or rows[0][:1] != ["scorer"]:
        raise ValueError(
            f"{path}: not a DeepLabCut CSV (expected header rows scorer, bodyparts, coords)"
        )
    header = {
        r[0]: r for r in rows[:4] if r and r[0] in ("scorer", "individuals", "bodyparts", "coords")
    }
    if "bodyparts" not in header or "coords" not in header:
        raise ValueError(f"{path}: missing the bodyparts or coords header row")
    parts, coords = header["bodyparts"], header["coords"]
    first = next(i for i, c in enumerate(coords) if c in ("x", "y"))
    columns: list[tuple[int, int, int]] = []  # (csv column, landmark, 0 for x / 1 for y)
    for c in range(first, len(parts)):
        if parts[c] not in MACAQUE.landmarks:
            raise ValueError(
                f"{path}: line 2, column {c + 1}: unknown landmark {parts[c]!r}; expected names of {', '.join(MACAQUE.landmarks)}"
            )
        if coords[c] not in ("x", "y"):
            raise ValueError(
                f"{path}: line 3, column {c + 1}: coords must be x or y, got {coords[c]!r}"
            )
        columns.append((c, MACAQUE.index(parts[c]), 0 if coords[c] == "x" else 1))
    start = len(header)
    by_file = _task_by_file(task)
    entries: dict[int, tuple[TaskImage, np.ndarray]] = {}
    for line, cells in enumerate(rows[start:], start=start + 1):
        if not any(cells):
            continue
        row = f"line {line}"
        image_path = "/".join(c for c in cells[:first] if c)
        name = PureWindowsPath(image_path).name
        image = by_file.get(name)
        if image is None:
            raise ValueError(f"{path}: {row}: image {image_path!r} is not an image of the task")
        if image.id in entries:
            raise ValueError(f"{path}: {row}: a second row for {image.file}")
        crop_xy = np.full((MACAQUE.n_landmarks, 2), np.nan)
        for c, j, axis in columns:
            text = cells[c].strip() if c < len(cells) else ""
            try:
                crop_xy[j, axis] = float(text) if text else np.nan
            except ValueError:
                raise ValueError(f"{path}: {row}, column {c + 1}: not a number: {text!r}") from None
        labelled = np.all(np.isfinite(crop_xy), axis=1)
        entries[image.id] = (image, _to_frame(path, row, image, crop_xy, labelled))
    return _collect(entries)
