"""``oms triangulate``: triangulate 2D detections into 3D landmarks.

``oms triangulate CALIBRATION.toml DETECTIONS.npz -o OUT.npz [--refine] [--skeleton NAME]
[--mode robust|dlt] [--threshold-mrad X] [--min-inliers N]``

DETECTIONS.npz holds ``points2d`` (F, V, J, 2) distorted pixels (NaN = missing), or
(F, V, A, J, 2) with an animal axis, and optionally ``confidence`` and ``visible``
(points2d without its last axis; a detection that is not visible is missing) and
``camera_names`` (V): the calibration camera of each view, in view order (default: the
calibration's cameras in file order). ``oms sim render``'s ground_truth.npz is read as it
is: its ``points2d_all``/``visible_all`` (every animal) are used where present, and its
other arrays (listed in ``SIM_GROUND_TRUTH_KEYS``) are ignored, saying so; any other
array is an error. OUT.npz gets ``points3d`` (F, [A,] J, 3) metres, ``n_inliers``,
``n_present``, ``reprojection_error_inliers``, ``reprojection_error_present`` px and
``valid`` (F, [A,] J), and ``camera_names`` (V). The output is written whole (through a
temporary file) and never over an input file.
"""

from __future__ import annotations

import argparse
import difflib
import os
import pathlib
import sys
import zipfile
import zlib

import numpy as np

from global_server.cli.errors import CommandError
from inference.geometry import SKELETONS, Rig, TriangulationResult, triangulate
from inference.geometry.atomic_write import atomic_write
from inference.geometry.triangulation import DEFAULT_MIN_INLIERS, DEFAULT_THRESHOLD_MRAD, MODES

DETECTION_KEYS = ("points2d", "confidence", "visible", "camera_names")
# What `oms sim render` adds beside the detections (acquisition/studio/export.py).
SIM_GROUND_TRUTH_KEYS = (
    "points3d", "actions", "action_names", "landmark_names", "edges", "masses_kg", "fps",
    "seed", "image_size", "visibility_tolerance_m", "visibility_own_part_radii",
    "points3d_all", "actions_all",
)  # fmt: skip
ALL_ANIMALS = {"points2d_all": "points2d", "visible_all": "visible"}
NO_SKELETON = "none"
NPY_MAGIC = b"\x93NUMPY"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "triangulate",
        help="triangulate 2D detections into 3D landmarks",
        description="Triangulate 2D detections (DETECTIONS.npz) into 3D landmarks (OUT.npz).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "calibration",
        metavar="CALIBRATION.toml",
        type=pathlib.Path,
        help="calibration file (aniposelib/Pose2Sim TOML layout)",
    )
    parser.add_argument(
        "detections",
        metavar="DETECTIONS.npz",
        type=pathlib.Path,
        help="points2d (F, V, [A,] J, 2) px; optional confidence, visible, camera_names (V)",
    )
    parser.add_argument(
        "-o",
        "--output",
        metavar="OUT.npz",
        type=pathlib.Path,
        required=True,
        help="where to write points3d, n_inliers, the reprojection errors, valid",
    )
    parser.add_argument(
        "--refine",
        action="store_true",
        help="refine the whole sequence (limb lengths, smoothness) after triangulating",
    )
    parser.add_argument(
        "--skeleton",
        choices=(*SKELETONS, NO_SKELETON),
        default="macaque",
        help="the detections' landmark set, whose left/right pairs are resolved "
        f"('{NO_SKELETON}': labels as detected)",
    )
    parser.add_argument("--mode", choices=MODES, default="robust", help="robust (RANSAC) or dlt (every view)")
    parser.add_argument(
        "--threshold-mrad",
        type=float,
        default=DEFAULT_THRESHOLD_MRAD,
        metavar="X",
        help="inlier threshold as an angle: milliradians = px at a 1000 px focal length",
    )
    parser.add_argument(
        "--min-inliers",
        type=int,
        default=DEFAULT_MIN_INLIERS,
        metavar="N",
        help="views a robust fit needs where that many are present",
    )
    parser.set_defaults(func=run)


def _same_file(a: pathlib.Path, b: pathlib.Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _read_member(archive: zipfile.ZipFile, name: str) -> np.ndarray:
    """One .npy member, its header checked against the member's size before reading."""
    info = archive.getinfo(name)
    with archive.open(info) as handle:
        if handle.read(len(NPY_MAGIC)) != NPY_MAGIC:
            raise ValueError(f"member {name!r} is not a .npy array")
        handle.seek(0)
        version = np.lib.format.read_magic(handle)
        read_header = (
            np.lib.format.read_array_header_1_0
            if version == (1, 0)
            else np.lib.format.read_array_header_2_0
        )
        shape, _fortran, dtype = read_header(handle)
        if dtype.hasobject:
            raise ValueError(f"member {name!r} holds Python objects ({dtype}), not numbers or text")
        nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if nbytes > info.file_size:
            raise ValueError(
                f"member {name!r} promises shape {shape} ({nbytes} bytes) but holds {info.file_size} bytes"
            )
        handle.seek(0)
        return np.lib.format.read_array(handle, allow_pickle=False)


def _read_archive(path: pathlib.Path) -> dict[str, np.ndarray]:
    expected = "expected a NumPy .npz archive (numpy.savez) holding points2d"
    with open(path, "rb") as handle:  # an absent file: OSError, the CLI's one line
        start = handle.read(len(NPY_MAGIC))
    if not start:
        raise CommandError(f"{path}: empty file; {expected}")
    if start == NPY_MAGIC:
        raise CommandError(f"{path}: a single .npy array; {expected}")
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        raise CommandError(f"{path}: not a .npz archive ({exc}); {expected}") from None
    try:
        with archive:
            return {
                name.removesuffix(".npy"): _read_member(archive, name) for name in archive.namelist()
            }
    except (
        zipfile.BadZipFile, ValueError, EOFError, OSError, zlib.error, NotImplementedError, MemoryError
    ) as exc:  # a member whose stored size itself is absurd can still exhaust memory
        raise CommandError(f"{path}: corrupt .npz archive: {exc}") from None


def _check_real(path: pathlib.Path, key: str, values: np.ndarray, *, finite: bool) -> np.ndarray:
    if values.dtype.kind not in "iuf":
        raise CommandError(f"{path}: {key} must be real numbers, got dtype {values.dtype}")
    values = values.astype(np.float64)
    if finite and np.isinf(values).any():
        where = tuple(int(i) for i in np.argwhere(np.isinf(values))[0])
        raise CommandError(f"{path}: {key} must be finite or NaN (missing), got {values[where]} at index {where}")
    return values


class Detections:
    """What DETECTIONS.npz gave: points2d (F, V, A, J, 2) (A = 1 without an animal axis)."""

    def __init__(self, path: pathlib.Path) -> None:
        arrays = _read_archive(path)
        used_all = [k for k in ALL_ANIMALS if k in arrays]
        first_animal = []
        if used_all:  # ground_truth.npz of a multi-animal scene: every animal, not the first
            for key in used_all:
                if ALL_ANIMALS[key] in arrays:
                    first_animal.append(ALL_ANIMALS[key])
                arrays[ALL_ANIMALS[key]] = arrays.pop(key)
        if "points2d" not in arrays:
            raise CommandError(f"{path}: no points2d array; it has {', '.join(sorted(arrays)) or 'none'}")
        extra = sorted(set(arrays) - set(DETECTION_KEYS))
        unknown = [k for k in extra if k not in SIM_GROUND_TRUTH_KEYS]
        if unknown:
            hints = []
            for k in unknown:
                close = difflib.get_close_matches(k, DETECTION_KEYS, n=1, cutoff=0.8)
                hints.append(f"{k!r} (did you mean {close[0]!r}?)" if close else repr(k))
            raise CommandError(
                f"{path}: unknown array(s) {', '.join(hints)}; expected {', '.join(DETECTION_KEYS)}"
                f" (and the other arrays of oms sim render's ground_truth.npz)"
            )
        self.ignored = first_animal + [k for k in extra if k in SIM_GROUND_TRUTH_KEYS]
        renamed = {ALL_ANIMALS[k]: k for k in used_all}
        self.used = [renamed.get(k, k) for k in DETECTION_KEYS if k in arrays]
        points2d = arrays["points2d"]
        if points2d.ndim not in (4, 5) or points2d.shape[-1] != 2:
            raise CommandError(
                f"{path}: points2d must have shape (F, V, J, 2) or (F, V, A, J, 2), got {points2d.shape}"
            )
        points2d = _check_real(path, "points2d", points2d, finite=False)
        self.has_animal_axis = points2d.ndim == 5
        if not self.has_animal_axis:
            points2d = points2d[:, :, None]
        shape = points2d.shape[:-1]
        per_point = {}
        for key in ("confidence", "visible"):
            values = arrays.get(key)
            if values is None:
                continue
            if key == "confidence":  # checked as given, so that an index names the file's element
                values = _check_real(path, "confidence", values, finite=True)
            if not self.has_animal_axis and values.ndim == 3:
                values = values[:, :, None]
            if values.shape != shape:
                given = shape if self.has_animal_axis else (shape[0], shape[1], shape[3])
                raise CommandError(
                    f"{path}: {key} must have shape {given} (points2d without its last axis), got {arrays[key].shape}"
                )
            per_point[key] = values
        confidence = per_point.get("confidence")
        visible = per_point.get("visible")
        if visible is not None:
            if visible.dtype != np.bool_:
                raise CommandError(f"{path}: visible must be booleans, got dtype {visible.dtype}")
            points2d = np.where(visible[..., None], points2d, np.nan)
        self.points2d = points2d
        self.confidence = confidence
        names = arrays.get("camera_names")
        if names is not None:
            if names.ndim != 1 or names.dtype.kind not in "US":
                raise CommandError(
                    f"{path}: camera_names must be a 1D array of strings, got {names.dtype} {names.shape}"
                )
            names = [str(n) for n in names.astype(str)]
        self.camera_names = names

    @property
    def n_animals(self) -> int:
        return self.points2d.shape[2]

    def animal(self, a: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(F, V, J, 2) detections and (F, V, J) confidence of animal ``a``."""
        confidence = None if self.confidence is None else self.confidence[:, :, a]
        return self.points2d[:, :, a], confidence


def _refine(
    points2d: np.ndarray, rig: Rig, result: TriangulationResult, confidence: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    # Imported here: refinement loads scipy.sparse, which plain triangulation does not need.
    from inference.geometry import refine_sequence

    # The raw detections: refine_sequence applies the result's left/right swaps itself.
    refined = refine_sequence(points2d, rig, result, confidence=confidence, skeleton=result.skeleton)
    return refined.points3d, refined.reprojection_error


def _write_npz(path: pathlib.Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``path`` whole, exactly under that name (np.savez would append .npz).

    Through the shared atomic writer: only a regular file is replaced (never ``/dev/null``
    or a FIFO), the file gets the usual mode, and a missing folder is named plainly.
    """
    with atomic_write(path) as handle:
        np.savez(handle, **arrays)


def _triangulate_animal(
    args: argparse.Namespace, rig: Rig, detections: Detections, a: int
) -> dict[str, np.ndarray]:
    points2d, confidence = detections.animal(a)
    skeleton = None if args.skeleton == NO_SKELETON else SKELETONS[args.skeleton]
    if skeleton is None and args.refine:
        raise CommandError(
            f"--refine needs the skeleton's limbs; pass --skeleton ({', '.join(SKELETONS)}) instead of {NO_SKELETON}"
        )
    if skeleton is not None and points2d.shape[2] != skeleton.n_landmarks:
        raise CommandError(
            f"{args.detections}: points2d has {points2d.shape[2]} landmarks, but --skeleton "
            f"{args.skeleton} has {skeleton.n_landmarks}; pass the detector's skeleton "
            f"({', '.join(f'{n} ({s.n_landmarks})' for n, s in SKELETONS.items())}) or --skeleton {NO_SKELETON}"
        )
    try:  # triangulate() checks the detections and options against the rig
        result = triangulate(
            points2d,
            rig,
            confidence,
            camera_names=detections.camera_names,
            skeleton=skeleton,
            mode=args.mode,
            threshold_mrad=args.threshold_mrad,
            min_inliers=args.min_inliers,
        )
    except ValueError as exc:  # an operator's input, not a bug: one line, exit status 2
        raise CommandError(str(exc)) from None
    out = {
        "points3d": result.points3d,
        "n_inliers": result.n_inliers,
        "n_present": result.n_present,
        "reprojection_error_inliers": result.reprojection_error_inliers,
        "reprojection_error_present": result.reprojection_error_present,
        "valid": result.valid,
    }
    if args.refine:
        used = rig if detections.camera_names is None else rig.subset(detections.camera_names)  # checked above
        # Refined points are fitted to the detections the refinement used; there is one
        # refined error, over those views.
        out["points3d"], refined_error = _refine(points2d, used, result, confidence)
        out["reprojection_error_refined"] = refined_error
    out["camera_names"] = np.array(result.camera_names)
    return out


def run(args: argparse.Namespace) -> int:
    for given in (args.calibration, args.detections):
        if _same_file(args.output, given):
            raise CommandError(
                f"output {str(args.output)!r} is an input file; refusing to overwrite it"
            )
    rig = Rig.load(args.calibration)
    detections = Detections(args.detections)
    per_animal = [_triangulate_animal(args, rig, detections, a) for a in range(detections.n_animals)]
    arrays = {"camera_names": per_animal[0]["camera_names"]}
    for key in per_animal[0]:
        if key != "camera_names":
            stacked = np.stack([o[key] for o in per_animal], axis=1)  # (F, A, ...)
            arrays[key] = stacked if detections.has_animal_axis else stacked[:, 0]
    _write_npz(args.output, arrays)
    valid = arrays["valid"]
    error = arrays["reprojection_error_present"]
    with np.errstate(invalid="ignore"):
        median_error = float(np.nanmedian(error)) if np.isfinite(error).any() else float("nan")
    animals = f" x {detections.n_animals} animals" if detections.has_animal_axis else ""
    ignored = f"; ignored {', '.join(detections.ignored)}" if detections.ignored else ""
    print(f"read {args.detections}: used {', '.join(detections.used)}{ignored}", file=sys.stdout)
    print(
        f"triangulated {valid.shape[0]} frames{animals} x {valid.shape[-1]} landmarks from "
        f"{len(arrays['camera_names'])} views{' (refined)' if args.refine else ''}: "
        f"{valid.mean() * 100 if valid.size else 0:.1f} % valid, "
        f"median reprojection error over present views {median_error:.2f} px -> {args.output}",
        file=sys.stdout,
    )

    return 0
