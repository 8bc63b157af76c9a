"""Skeleton prior: a test for the annotations that leave-one-out cannot check (1-2 views).

One animal is annotated all session, so its bone lengths are fixed: they are measured
robustly from the landmarks that leave-one-out verified (median over every keyframe of
the set where both ends of a bone are verified, spread as 1.4826 x the median absolute
deviation) and then hold for the landmarks that only one or two views see. A landmark
with one annotation is on a ray; it must come within a bone's tolerance of each of its
verified skeleton neighbours' spheres (bone length about the neighbour) at one depth
along that ray, widened by the annotation's own threshold cone at that depth. With two
annotations the depth is searched along each ray where the other view reprojects within
its threshold. The tolerance is ``bone_sigmas`` robust standard deviations of the
measured length: it comes from the data (triangulation noise of the verified points,
and whatever the "bone" really varies by: a shoulder-to-hand distance bends at the
elbow), so it widens by itself on an animal, rig or landmark set where the lengths are
less certain, and a bigger animal with the same spread gets the same tolerance in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.geometry.rig import Rig
from inference.geometry.skeleton import Skeleton

# A Gaussian leaves 4 sigma in 6e-5 of the cases: a clean annotation is almost never flagged.
DEFAULT_BONE_SIGMAS = 4.0
# Fewer verified samples than this and a bone's median and spread mean little: not used.
MIN_BONE_SAMPLES = 10
MAD_TO_SIGMA = 1.4826
# Depth search along a ray: a step of a quarter of the smallest tolerance, at most this many.
MAX_DEPTH_SAMPLES = 4000


@dataclass(frozen=True)
class BoneLengths:
    """Per skeleton edge (E,): ``length_m`` median (NaN: fewer than ``min_samples``),
    ``scale_m`` robust standard deviation, ``samples`` frames that measured it."""

    skeleton: Skeleton
    length_m: np.ndarray
    scale_m: np.ndarray
    samples: np.ndarray

    def tolerance_m(self, bone_sigmas: float) -> np.ndarray:
        """(E,) the allowed deviation from the median length, metres (NaN: bone unused)."""
        check_bone_sigmas(bone_sigmas)
        return bone_sigmas * self.scale_m

    def as_dict(self) -> dict:
        return {
            f"{self.skeleton.landmarks[a]}-{self.skeleton.landmarks[b]}": {
                "length_m": None if np.isnan(length) else round(float(length), 4),
                "scale_m": None if np.isnan(scale) else round(float(scale), 4),
                "samples": int(n),
            }
            for (a, b), length, scale, n in zip(
                self.skeleton.edges, self.length_m, self.scale_m, self.samples, strict=True
            )
        }


def check_bone_sigmas(bone_sigmas: float) -> None:
    if not (isinstance(bone_sigmas, int | float) and np.isfinite(bone_sigmas) and bone_sigmas > 0):
        raise ValueError(f"bone_sigmas must be a finite number > 0, got {bone_sigmas!r}")


def check_skeleton(skeleton: Skeleton, landmarks: tuple[str, ...]) -> None:
    """The prior's skeleton must name exactly the annotations' landmarks, in their order."""
    if tuple(skeleton.landmarks) != tuple(landmarks):
        raise ValueError(
            f"skeleton {skeleton.name!r} has landmarks {', '.join(skeleton.landmarks)}; "
            f"the annotations have {', '.join(landmarks)}"
        )


def estimate_bone_lengths(
    points3d: np.ndarray, skeleton: Skeleton, *, min_samples: int = MIN_BONE_SAMPLES
) -> BoneLengths:
    """Median and robust spread of every bone over frames (F, J, 3) of verified landmarks
    (NaN: not verified in that frame)."""
    points3d = np.asarray(points3d, dtype=np.float64)
    if points3d.ndim != 3 or points3d.shape[1:] != (skeleton.n_landmarks, 3):
        raise ValueError(
            f"points3d must be (frames, {skeleton.n_landmarks}, 3), got {points3d.shape}"
        )
    if min_samples < 2:
        raise ValueError(f"min_samples must be >= 2, got {min_samples!r}")
    parent, child = np.array(skeleton.edges, dtype=int).reshape(-1, 2).T
    lengths = np.linalg.norm(points3d[:, parent] - points3d[:, child], axis=-1)  # (F, E)
    samples = np.isfinite(lengths).sum(axis=0)
    enough = samples >= min_samples
    median = np.full(len(parent), np.nan)
    scale = np.full(len(parent), np.nan)
    if enough.any():
        median[enough] = np.nanmedian(lengths[:, enough], axis=0)
        mad = np.nanmedian(np.abs(lengths[:, enough] - median[enough]), axis=0)
        scale[enough] = MAD_TO_SIGMA * mad
    return BoneLengths(skeleton, median, scale, samples)


def neighbours(
    bones: BoneLengths, landmark: int, points3d: np.ndarray, bone_sigmas: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The verified skeleton neighbours of ``landmark`` in one frame's (J, 3) points:
    (positions (K, 3), bone lengths (K,), tolerances (K,)); bones without a length skipped."""
    tolerance = bones.tolerance_m(bone_sigmas)
    where, length, tol = [], [], []
    for e, (a, b) in enumerate(bones.skeleton.edges):
        if landmark not in (a, b) or np.isnan(bones.length_m[e]):
            continue
        other = b if landmark == a else a
        if np.all(np.isfinite(points3d[other])):
            where.append(points3d[other])
            length.append(bones.length_m[e])
            tol.append(tolerance[e])
    return np.array(where).reshape(-1, 3), np.array(length), np.array(tol)


def _ray(rig: Rig, camera: str, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cam = rig[camera]
    x, y = cam.undistort(np.asarray(xy, dtype=np.float64)[None])[0]
    direction = cam.rotation.T @ np.array([x, y, 1.0])
    return cam.center, direction / np.linalg.norm(direction)


def ray_consistent(
    rig: Rig,
    views: list[tuple[str, np.ndarray, float]],
    where: np.ndarray,
    length: np.ndarray,
    tolerance: np.ndarray,
) -> bool:
    """Whether one landmark's annotations ``views`` [(camera, xy, threshold_px)], one or
    two, can be one point that keeps every bone to the neighbours ``where`` (K, 3) within
    ``length`` +- ``tolerance`` (K,). The depth is searched along each annotation's ray;
    at depth t a point may be off the ray by the threshold cone, t x threshold / focal,
    which widens the tolerance by as much; with two annotations only the depths where the
    other one reprojects within its threshold count. No neighbour: True (nothing to test)."""
    if len(where) == 0:
        return True
    if not 1 <= len(views) <= 2:
        raise ValueError(f"a ray test takes one or two annotations, got {len(views)}")
    step = max(float(np.min(tolerance)) / 4.0, 1e-4)
    for k, (camera, xy, threshold_px) in enumerate(views):
        origin, direction = _ray(rig, camera, xy)
        # depths where the ray can be within reach of every neighbour's sphere
        along = (where - origin) @ direction
        reach = length + tolerance
        reach = reach + float(np.max(along + reach)) * threshold_px / rig[camera].focal
        lo = max(float(np.max(along - reach)), 1e-3)
        hi = float(np.min(along + reach))
        if hi <= lo:
            continue
        n = int(min(MAX_DEPTH_SAMPLES, np.ceil((hi - lo) / step) + 1))
        t = np.linspace(lo, hi, n)
        points = origin + t[:, None] * direction  # (n, 3)
        cone = t * threshold_px / rig[camera].focal  # (n,)
        distance = np.linalg.norm(points[:, None, :] - where[None], axis=-1)  # (n, K)
        # two independent allowances, each some sigmas of its own noise: added in quadrature
        allowed = np.sqrt(tolerance**2 + cone[:, None] ** 2)
        ok = np.all(np.abs(distance - length) <= allowed, axis=1)
        if len(views) == 2:
            other_camera, other_xy, other_threshold = views[1 - k]
            residual = np.linalg.norm(rig[other_camera].project(points) - other_xy, axis=-1)
            ok &= residual <= other_threshold
        if ok.any():
            return True
    return False
