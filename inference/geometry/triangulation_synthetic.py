"""Synthetic macaque poses, motion and their 2D detections, for tests and benchmarks.

Independent poses (triangulation): a rigid quadruped template of the 13 MACAQUE landmarks
(left and right limbs ~15 cm apart), jittered per landmark, turned to a random heading
and placed at random inside the enclosure, then projected through a rig. Detections off
the image are missing (NaN), as a detector would report them; noise, outliers (uniform
in the image), missing views and left/right swaps are added on request.

Motion (refinement): :func:`macaque_motion` is a smooth random walk of a skeleton with
fixed bone lengths (``MOTION_BONE_LENGTHS_M``), and :func:`observe_motion` its noisy
detections with outliers displaced a bounded distance. Deterministic given the generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE

# Body frame (metres): x forward, y to the animal's left, z up; standing on all fours.
MACAQUE_TEMPLATE_M = np.array(
    [
        (0.26, 0.00, 0.36),  # nose
        (0.19, 0.00, 0.40),  # head
        (0.11, 0.00, 0.33),  # neck
        (0.08, -0.08, 0.29),  # right_shoulder
        (0.10, -0.08, 0.02),  # right_hand
        (0.08, 0.08, 0.29),  # left_shoulder
        (0.10, 0.08, 0.02),  # left_hand
        (-0.20, 0.00, 0.31),  # hip
        (-0.17, -0.07, 0.16),  # right_knee
        (-0.22, -0.07, 0.02),  # right_foot
        (-0.17, 0.07, 0.16),  # left_knee
        (-0.22, 0.07, 0.02),  # left_foot
        (-0.31, 0.00, 0.36),  # tail
    ]
)
POSE_JITTER_M = 0.02
# Where the animal's body frame origin may be (x, y, z): the floor, and climbing.
PLACEMENT_LOW_M = (-0.8, -0.8, 0.0)
PLACEMENT_HIGH_M = (0.8, 0.8, 1.3)


# Motion: bone lengths (metres) in MACAQUE.edges order, and each child's rest direction
# (animal facing +x, on all fours).
MOTION_BONE_LENGTHS_M = np.array(
    [0.10, 0.07, 0.08, 0.30, 0.08, 0.30, 0.35, 0.25, 0.25, 0.25, 0.25, 0.40]
)
_MOTION_REST_BY_NAME = {
    "head": (0.6, 0.0, 0.8), "nose": (1.0, 0.0, -0.3),
    "right_shoulder": (0.0, -1.0, -0.3), "right_hand": (0.2, 0.0, -1.0),
    "left_shoulder": (0.0, 1.0, -0.3), "left_hand": (0.2, 0.0, -1.0),
    "hip": (-1.0, 0.0, 0.0), "right_knee": (0.1, -0.3, -1.0), "right_foot": (-0.1, 0.0, -1.0),
    "left_knee": (0.1, 0.3, -1.0), "left_foot": (-0.1, 0.0, -1.0), "tail": (-1.0, 0.0, 0.3),
}  # fmt: skip
MOTION_REST_DIRECTIONS = {MACAQUE.index(name): d for name, d in _MOTION_REST_BY_NAME.items()}
MOTION_ROOT_M = (0.0, 0.0, 0.75)  # mean position of the root (neck)


@dataclass(frozen=True)
class SyntheticDetections:
    points3d: np.ndarray  # (F, J, 3) ground truth, metres
    points2d: np.ndarray  # (F, V, J, 2) detections, distorted pixels, NaN = missing
    clean2d: np.ndarray  # (F, V, J, 2) noise-free projections (NaN off the image)
    outliers: np.ndarray  # (F, V, J) bool, replaced by a uniform random pixel
    swapped_views: np.ndarray  # (F, V) bool, views whose left and right labels are exchanged


def macaque_poses(n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(F, 13, 3) random standing/climbing poses inside the studio, metres."""
    yaw = rng.uniform(0.0, 2.0 * np.pi, n_frames)
    cos, sin = np.cos(yaw), np.sin(yaw)
    rotation = np.zeros((n_frames, 3, 3))
    rotation[:, 0, 0], rotation[:, 0, 1] = cos, -sin
    rotation[:, 1, 0], rotation[:, 1, 1] = sin, cos
    rotation[:, 2, 2] = 1.0
    body = MACAQUE_TEMPLATE_M[None] + rng.normal(
        0.0, POSE_JITTER_M, (n_frames, *MACAQUE_TEMPLATE_M.shape)
    )
    origin = rng.uniform(PLACEMENT_LOW_M, PLACEMENT_HIGH_M, (n_frames, 3))
    return np.einsum("fij,fkj->fki", rotation, body) + origin[:, None, :]


def project_detections(rig: Rig, points3d: np.ndarray) -> np.ndarray:
    """(F, J, 3) -> (F, V, J, 2) distorted pixels, NaN where off a camera's image."""
    pixels = np.moveaxis(rig.project(points3d), 0, 1).copy()
    sizes = np.array([cam.size for cam in rig], dtype=np.float64)  # (V, 2) width, height
    with np.errstate(invalid="ignore"):
        inside = np.all((pixels >= -0.5) & (pixels <= sizes[None, :, None, :] - 0.5), axis=-1)
    pixels[~inside] = np.nan
    return pixels


def synthetic_detections(
    rig: Rig,
    n_frames: int,
    *,
    seed: int = 0,
    noise_px: float = 2.0,
    outlier_fraction: float = 0.0,
    swap_fraction: float = 0.0,
    points3d: np.ndarray | None = None,
) -> SyntheticDetections:
    """Detections of random poses (or of ``points3d`` (F, J, 3)) seen by ``rig``.

    ``outlier_fraction`` of the visible detections are replaced by a pixel uniform in the
    image; in ``ceil(swap_fraction * V)`` views per frame (chosen at random), every
    symmetric pair of the skeleton has its left and right labels exchanged (J = 13 only).
    """
    rng = np.random.default_rng(seed)
    truth = (
        macaque_poses(n_frames, rng) if points3d is None else np.asarray(points3d, dtype=np.float64)
    )
    clean = project_detections(rig, truth)
    noisy = clean + rng.normal(0.0, noise_px, clean.shape) if noise_px > 0 else clean.copy()
    n_frames, n_views, n_joints = clean.shape[:3]
    outliers = (rng.random((n_frames, n_views, n_joints)) < outlier_fraction) & np.isfinite(
        clean[..., 0]
    )
    sizes = np.array([cam.size for cam in rig], dtype=np.float64)
    uniform = rng.uniform(0.0, 1.0, noisy.shape) * sizes[None, :, None, :] - 0.5
    noisy[outliers] = uniform[outliers]
    swapped_views = np.zeros((n_frames, n_views), dtype=bool)
    n_swapped = int(np.ceil(swap_fraction * n_views)) if swap_fraction > 0 else 0
    if n_swapped:
        if n_joints != MACAQUE.n_landmarks:
            raise ValueError(
                f"swaps need the {MACAQUE.n_landmarks} MACAQUE landmarks, got {n_joints}"
            )
        order = np.argsort(rng.random((n_frames, n_views)), axis=1)[:, :n_swapped]
        np.put_along_axis(swapped_views, order, True, axis=1)
        noisy = np.where(
            swapped_views[..., None, None], noisy[:, :, MACAQUE.swap_permutation], noisy
        )
    return SyntheticDetections(truth, noisy, clean, outliers, swapped_views)


def smooth_noise(rng: np.random.Generator, n: int, dim: int, sigma_frames: float) -> np.ndarray:
    """(n, dim) unit-variance noise, Gaussian-smoothed over time."""
    half = int(3 * sigma_frames)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_frames) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))
    white = rng.normal(size=(n + 2 * half, dim))
    return np.stack([np.convolve(white[:, d], kernel, mode="valid") for d in range(dim)], axis=1)


def macaque_motion(
    rng: np.random.Generator,
    n_frames: int,
    *,
    wander_m: tuple[float, float, float] = (0.2, 0.2, 0.04),
    wander_sigma_frames: float = 12.0,
) -> np.ndarray:
    """(F, J, 3) a smooth random walk of the skeleton with fixed bone lengths, metres.

    The root wanders about ``MOTION_ROOT_M`` by ``wander_m`` (standard deviation per
    axis), smoothed over ``wander_sigma_frames``; the heading drifts and every limb
    wobbles about its rest direction.
    """
    points = np.zeros((n_frames, MACAQUE.n_landmarks, 3))
    wander = smooth_noise(rng, n_frames, 3, wander_sigma_frames) * np.asarray(wander_m)
    points[:, MACAQUE.root] = np.asarray(MOTION_ROOT_M) + wander
    yaw = np.cumsum(smooth_noise(rng, n_frames, 1, 8)[:, 0]) * 0.02
    c, s = np.cos(yaw), np.sin(yaw)
    for (parent, child), length in zip(MACAQUE.edges, MOTION_BONE_LENGTHS_M, strict=True):
        rest = np.array(MOTION_REST_DIRECTIONS[child])
        rest /= np.linalg.norm(rest)
        d = rest + 0.25 * smooth_noise(rng, n_frames, 3, 6)
        d = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
        points[:, child] = points[:, parent] + length * d / np.linalg.norm(d, axis=1, keepdims=True)
    return points


def observe_motion(
    rig: Rig,
    truth: np.ndarray,
    rng: np.random.Generator,
    *,
    noise_px: float,
    outlier_fraction: float,
    outlier_offset_px: tuple[float, float] = (30.0, 150.0),
) -> tuple[np.ndarray, np.ndarray]:
    """(F, V, J, 2) noisy distorted-pixel detections of (F, J, 3) ``truth``, and the
    (F, V, J) mask of the outliers: detections moved ``outlier_offset_px`` (low, high)
    in a random direction (a near miss, a neighbouring limb, or far off)."""
    points2d = np.moveaxis(rig.project(truth), 0, 1)
    points2d = points2d + rng.normal(scale=noise_px, size=points2d.shape)
    outliers = rng.random(points2d.shape[:3]) < outlier_fraction
    angle = rng.uniform(0.0, 2.0 * np.pi, outliers.sum())
    radius = rng.uniform(*outlier_offset_px, outliers.sum())
    points2d[outliers] += np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    return points2d, outliers
