"""Ground truth per view: 2D landmarks in distorted pixels and their visibility.

Visibility rule: a landmark is visible from a camera when it is in front of the
camera, projects inside the image, and the straight ray from the optical centre to it
enters no surface meaningfully before it:

* a capsule that does not contain the landmark occludes it when the ray enters that
  capsule more than ``VISIBILITY_TOLERANCE_M`` before the landmark;
* a capsule that contains it (landmarks sit on capsule axes, so the ray always crosses
  at least one radius of their own body part) occludes it only when the ray enters it
  more than ``OWN_PART_RADII`` radii plus the tolerance before the landmark: the part
  itself hides the landmark only when seen nearly end-on from its far side (a hand seen
  down the length of its arm), not when the ray grazes the part's end obliquely;
* a barrel occludes it like a capsule that does not contain it.

The same capsules are what the renderer draws, so a landmark flagged visible lies on
the animal's visible surface, within one capsule radius.
"""

from __future__ import annotations

import numpy as np

from acquisition.studio.raycast import barrel_entry, capsule_entry
from acquisition.studio.scene import Capsules, Scene
from inference.geometry.camera import Camera
from inference.geometry.rig import Rig

VISIBILITY_TOLERANCE_M = 0.005
OWN_PART_RADII = 2.0


def _distance_to_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., N, K) distances of points (..., N, 3) to segments a-b (..., K, 3)."""
    p = points[..., :, None, :]
    ba = (b - a)[..., None, :, :]
    pa = p - a[..., None, :, :]
    baba = np.sum(ba * ba, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.where(baba > 0, np.sum(pa * ba, axis=-1) / baba, 0.0), 0.0, 1.0)
    return np.linalg.norm(pa - s[..., None] * ba, axis=-1)


def landmark_visibility(
    camera: Camera, points: np.ndarray, capsules: Capsules, barrels: np.ndarray
) -> np.ndarray:
    """Visibility of landmarks (..., N, 3) given the capsules (..., K, 3) of the same instant.

    Leading axes (frames) broadcast between ``points`` and the capsule ends; ``barrels``
    is (B, 4). Returns (..., N) bool; see the module docstring for the rule.
    """
    points = np.asarray(points, dtype=np.float64)
    centre = camera.center
    ray = points - centre  # the landmark is at ray parameter 1
    length = np.linalg.norm(ray, axis=-1)
    entry = capsule_entry(
        centre,
        ray[..., :, None, :],
        capsules.a[..., None, :, :],
        capsules.b[..., None, :, :],
        capsules.radius,
    )
    inside = _distance_to_segments(points, capsules.a, capsules.b) <= capsules.radius + 1e-9
    allowance = np.where(inside, OWN_PART_RADII * capsules.radius, 0.0) + VISIBILITY_TOLERANCE_M
    with np.errstate(divide="ignore", invalid="ignore"):
        occluded = np.any(entry < 1.0 - allowance / length[..., None], axis=-1)
        if len(barrels):
            t_barrel, _ = barrel_entry(centre, ray, barrels)
            occluded |= t_barrel < 1.0 - VISIBILITY_TOLERANCE_M / length
    width, height = camera.size
    uv = camera.project(points)
    in_frame = (
        (camera.world_to_camera(points)[..., 2] > 0)
        & (uv[..., 0] >= -0.5)
        & (uv[..., 0] < width - 0.5)
        & (uv[..., 1] >= -0.5)
        & (uv[..., 1] < height - 0.5)
    )
    return in_frame & ~occluded


def scene_ground_truth(scene: Scene, rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """(points2d (F, V, A, J, 2) distorted pixels, NaN behind a camera; visible (F, V, A, J))."""
    n_frames, n_animals, n_joints, _ = scene.points3d.shape
    flat = scene.points3d.reshape(n_frames, n_animals * n_joints, 3)
    capsules = scene.capsules_of(scene.points3d)
    barrels = scene.enclosure.barrel_array()
    points2d = np.moveaxis(rig.project(scene.points3d), 0, 1)
    visible = np.stack([landmark_visibility(cam, flat, capsules, barrels) for cam in rig], axis=1)
    return points2d, visible.reshape(n_frames, len(rig), n_animals, n_joints)
