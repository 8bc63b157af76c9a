"""``oms triangulate``: triangulate 2D detections into 3D landmarks.

``oms triangulate CALIBRATION.toml DETECTIONS.npz -o OUT.npz [--refine] [--threshold-px X]``

DETECTIONS.npz holds ``points2d`` (F, V, J, 2) distorted pixels (NaN = missing), and
optionally ``confidence`` (F, V, J) and ``camera_names`` (V): the calibration camera of
each view, in view order (default: the calibration's cameras in file order). Other
arrays are ignored, so ``oms sim render``'s ground_truth.npz is read as it is; a name
close to one of the three (``confidences``) is refused as a typo. OUT.npz
gets ``points3d`` (F, J, 3) metres, ``n_inliers`` (F, J), ``reprojection_error`` (F, J)
px, ``valid`` (F, J) and ``camera_names`` (V). The output is written whole (through a
temporary file) and never over an input file.
"""

from __future__ import annotations

import argparse
import difflib
import os
import pathlib
import sys
import zipfile

import numpy as np

from global_server.cli.errors import CommandError, operator_input
from inference.geometry import Rig, TriangulationResult, triangulate
from inference.geometry.atomic_write import atomic_write
from inference.geometry.triangulation import DEFAULT_THRESHOLD_PX

DETECTION_KEYS = ("points2d", "confidence", "camera_names")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "triangulate",
        help="triangulate 2D detections into 3D landmarks",
        description="Triangulate 2D detections (DETECTIONS.npz) into 3D landmarks (OUT.npz).",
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
        help="points2d (F, V, J, 2) px, optional confidence (F, V, J), camera_names (V)",
    )
    parser.add_argument(
        "-o",
        "--output",
        metavar="OUT.npz",
        type=pathlib.Path,
        required=True,
        help="where to write points3d, n_inliers, reprojection_error",
    )
    parser.add_argument(
        "--refine",
        action="store_true",
        help="refine the whole sequence (limb lengths, smoothness) after triangulating",
    )
    parser.add_argument(
        "--threshold-px",
        type=float,
        default=DEFAULT_THRESHOLD_PX,
        metavar="X",
        help=f"RANSAC inlier threshold on the reprojection error (default {DEFAULT_THRESHOLD_PX:g} px)",
    )
    parser.set_defaults(func=run)


def _same_file(a: pathlib.Path, b: pathlib.Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _load_detections(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray | None, list[str] | None]:
    try:
        loaded = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError) as exc:
        # NumPy reads a file that is neither .npz nor .npy as a pickle, which is refused.
        raise CommandError(f"{path}: not a .npz archive ({exc})") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise CommandError(f"{path}: not a .npz archive (a single .npy array)")
    with loaded as data:
        arrays = {key: data[key] for key in data.files}
    if "points2d" not in arrays:
        raise CommandError(
            f"{path}: no points2d array; it has {', '.join(sorted(arrays)) or 'none'}"
        )
    # Other arrays ride along (the simulated studio's ground_truth.npz adds visible,
    # points3d, actions, ...), but a near-miss of a known name is a typo that would
    # silently drop the confidences or the view order: refuse it. (points2d is required,
    # so its misspelling already fails; points3d is a legitimate neighbour of it.)
    extra = sorted(set(arrays) - set(DETECTION_KEYS))
    optional = DETECTION_KEYS[1:]
    misspelt = [k for k in extra if difflib.get_close_matches(k, optional, n=1, cutoff=0.8)]
    if misspelt:
        raise CommandError(
            f"{path}: unknown array(s) {', '.join(map(repr, misspelt))}; expected {', '.join(DETECTION_KEYS)}"
        )
    points2d = arrays["points2d"]
    if (
        points2d.ndim != 4
        or points2d.shape[-1] != 2
        or not np.issubdtype(points2d.dtype, np.number)
    ):
        raise CommandError(
            f"{path}: points2d must be numbers of shape (F, V, J, 2), got {points2d.dtype} {points2d.shape}"
        )
    confidence = arrays.get("confidence")
    if confidence is not None and confidence.shape != points2d.shape[:-1]:
        raise CommandError(
            f"{path}: confidence must have shape {points2d.shape[:-1]} (points2d without its last axis), got {confidence.shape}"
        )
    names = arrays.get("camera_names")
    if names is not None:
        if names.ndim != 1 or names.dtype.kind not in "US":
            raise CommandError(
                f"{path}: camera_names must be a 1D array of strings, got {names.dtype} {names.shape}"
            )
        names = [str(n) for n in names.astype(str)]
    return points2d.astype(np.float64), confidence, names


def _refine(
    points2d: np.ndarray, rig: Rig, result: TriangulationResult, confidence: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    # Imported here: refinement loads scipy.sparse, which plain triangulation does not need.
    from inference.geometry import refine_sequence

    # The raw detections: refine_sequence applies the result's left/right swaps itself.
    refined = refine_sequence(points2d, rig, result, confidence=confidence)
    return refined.points3d, refined.reprojection_error


def _write_npz(path: pathlib.Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``path`` whole, exactly under that name (np.savez would append .npz).

    Through the shared atomic writer: only a regular file is replaced (never ``/dev/null``
    or a FIFO), the file gets the usual mode, and a missing folder is named plainly.
    """
    with atomic_write(path) as handle:
        np.savez(handle, **arrays)


def run(args: argparse.Namespace) -> int:
    for given in (args.calibration, args.detections):
        if _same_file(args.output, given):
            raise CommandError(
                f"output {str(args.output)!r} is an input file; refusing to overwrite it"
            )
    rig = Rig.load(args.calibration)
    points2d, confidence, names = _load_detections(args.detections)
    with operator_input():  # triangulate() checks the detections and options against the rig
        result = triangulate(
            points2d, rig, confidence, threshold_px=args.threshold_px, camera_names=names
        )
    points3d, error = result.points3d, result.reprojection_error
    if args.refine:
        with operator_input():
            used = rig if names is None else rig.subset(names)
        points3d, error = _refine(points2d, used, result, confidence)
    _write_npz(
        args.output,
        {
            "points3d": points3d,
            "n_inliers": result.n_inliers,
            "reprojection_error": error,
            "valid": result.valid,
            "camera_names": np.array(result.camera_names),
        },
    )
    n_frames, n_joints = result.valid.shape
    with np.errstate(invalid="ignore"):
        median_error = float(np.nanmedian(error)) if np.isfinite(error).any() else float("nan")
    print(
        f"triangulated {n_frames} frames x {n_joints} landmarks from {len(result.camera_names)} views"
        f"{' (refined)' if args.refine else ''}: {result.valid.mean() * 100 if result.valid.size else 0:.1f} % valid, "
        f"median reprojection error {median_error:.2f} px -> {args.output}",
        file=sys.stdout,
    )
    return 0
