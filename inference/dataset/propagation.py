"""Propagation: verified 3D landmarks projected into every view that sees them.

Per frame, the landmarks are triangulated (least squares, every kept annotation) from
the verified annotations; each is then projected into every camera of the rig and kept
where it falls inside the frame and is not occluded. Occlusion comes from the body
model: the animal's own limbs as capsules around the skeleton's edges (radii of an 8 kg
macaque scaled by the animal's neck-to-hip length), and a landmark is hidden when the
ray from the camera to it passes through a capsule it does not belong to, before it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.dataset.annotations import Annotations
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation import triangulate

# Capsule radii of an 8 kg macaque per MACAQUE edge, edge order (neck-head, head-nose,
# neck-shoulder, arm, ..., neck-hip trunk, thighs, shins, tail), and its trunk length.
EDGE_RADII_M = np.array(
    [0.052, 0.042, 0.040, 0.030, 0.040, 0.030, 0.075, 0.042, 0.025, 0.042, 0.025, 0.013]
)
HEAD_RADIUS_M = 0.040
REFERENCE_TRUNK_M = 0.30
OCCLUSION_TOLERANCE_M = 0.01


@dataclass(frozen=True)
class Labels:
    """Labels per (frame, camera): ``frames`` (N,), ``cameras`` (N,), ``points`` (N, 13, 2)
    distorted pixels, ``visible`` (N, 13), ``annotated`` (N, 13) the label is a (kept)
    annotation rather than a projection; ``points3d`` (F, 13, 3) per distinct frame
    ``frame_ids`` (F,)."""

    frames: np.ndarray
    cameras: tuple[str, ...]
    points: np.ndarray
    visible: np.ndarray
    annotated: np.ndarray
    points3d: np.ndarray
    frame_ids: np.ndarray

    def save(self, path) -> None:
        np.savez(path, frames=self.frames, cameras=np.array(self.cameras), points=self.points,
                 visible=self.visible, annotated=self.annotated, points3d=self.points3d,
                 frame_ids=self.frame_ids)  # fmt: skip

    @classmethod
    def load(cls, path) -> Labels:
        try:
            with np.load(path) as d:
                return cls(d["frames"], tuple(str(c) for c in d["cameras"]), d["points"], d["visible"],
                           d["annotated"], d["points3d"], d["frame_ids"])  # fmt: skip
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(
                f"{path}: not a labels file of 'oms dataset propagate' ({exc})"
            ) from None


def body_capsules(points3d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a (..., K, 3), b (..., K, 3), radius (..., K)) of poses (..., 13, 3): one capsule per
    skeleton edge plus a sphere at the head; a missing landmark's capsules are NaN."""
    parents = np.array([p for p, _ in MACAQUE.edges] + [MACAQUE.index("head")])
    children = np.array([c for _, c in MACAQUE.edges] + [MACAQUE.index("head")])
    neck, hip = MACAQUE.index("neck"), MACAQUE.index("hip")
    trunk = np.linalg.norm(points3d[..., neck, :] - points3d[..., hip, :], axis=-1)
    scale = np.where(np.isfinite(trunk), trunk / REFERENCE_TRUNK_M, 1.0)
    radii = np.concatenate([EDGE_RADII_M, [HEAD_RADIUS_M]]) * scale[..., None]
    return points3d[..., parents, :], points3d[..., children, :], radii


def occluded(camera_centre: np.ndarray, points3d: np.ndarray) -> np.ndarray:
    """(..., 13) True where the ray from ``camera_centre`` (3,) to each landmark of poses
    (..., 13, 3) passes through a capsule not attached to that landmark, before it."""
    a, b, radius = body_capsules(points3d)
    parents = np.array([p for p, _ in MACAQUE.edges] + [MACAQUE.index("head")])
    children = np.array([c for _, c in MACAQUE.edges] + [MACAQUE.index("head")])
    j = np.arange(MACAQUE.n_landmarks)
    attached = (parents[None, :] == j[:, None]) | (children[None, :] == j[:, None])  # (13, K)
    p = points3d[..., :, None, :]  # (..., 13, 1, 3) ray end; ray start = camera centre
    d1 = p - camera_centre  # ray direction (to the landmark at s = 1)
    d2 = (b - a)[..., None, :, :]  # (..., 1, K, 3)
    r = camera_centre - a[..., None, :, :]
    # closest approach of segment (centre + s d1, s in [0, 1]) and (a + t d2, t in [0, 1])
    aa = np.sum(d1 * d1, -1)
    ee = np.sum(d2 * d2, -1)
    ff = np.sum(d2 * r, -1)
    cc = np.sum(d1 * r, -1)
    bb = np.sum(d1 * d2, -1)
    denom = aa * ee - bb * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12, (bb * ff - cc * ee) / denom, 0.0)
        s = np.clip(s, 0.0, 1.0)
        t = np.where(ee > 1e-12, (bb * s + ff) / ee, 0.0)
        t = np.clip(t, 0.0, 1.0)
        s = np.where(aa > 1e-12, np.clip((bb * t - cc) / aa, 0.0, 1.0), 0.0)
    closest = np.linalg.norm(
        camera_centre + s[..., None] * d1 - (a[..., None, :, :] + t[..., None] * d2), axis=-1
    )
    length = np.sqrt(aa)
    before = s < 1.0 - (radius[..., None, :] + OCCLUSION_TOLERANCE_M) / np.maximum(length, 1e-9)
    hits = (closest < radius[..., None, :]) & before & ~attached
    return np.any(np.nan_to_num(hits, nan=False), axis=-1)


def propagate(annotations: Annotations, rig: Rig) -> Labels:
    """Triangulate each annotated frame and label every camera of ``rig`` (the kept
    annotations stay as annotated); see the module docstring."""
    frame_ids = np.unique(annotations.frames)
    view_of = rig.indices_of(list(annotations.cameras))
    row = np.searchsorted(frame_ids, annotations.frames)
    full = np.full((len(frame_ids), len(rig), MACAQUE.n_landmarks, 2), np.nan)
    full[row, view_of] = annotations.points
    result = triangulate(full, rig, mode="dlt")
    points3d = np.where(result.valid[..., None], result.points3d, np.nan)
    frames, cameras, points, visible, annotated = [], [], [], [], []
    for v, camera in enumerate(rig):
        uv = camera.project(points3d)  # (F, 13, 2)
        depth = camera.world_to_camera(points3d)[..., 2]
        w, h = camera.size
        inside = (
            (depth > 0)
            & (uv[..., 0] >= -0.5)
            & (uv[..., 0] < w - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] < h - 0.5)
        )
        seen = inside & ~occluded(camera.center, points3d) & np.isfinite(uv[..., 0])
        own = np.isfinite(full[:, v, :, 0])
        label = np.where(own[..., None], full[:, v], uv)
        keep = (seen | own).any(axis=1)
        for f in np.flatnonzero(keep):
            frames.append(int(frame_ids[f]))
            cameras.append(camera.name)
            points.append(label[f])
            visible.append(seen[f] | own[f])
            annotated.append(own[f])
    return Labels(
        np.array(frames, dtype=int), tuple(cameras),
        np.array(points).reshape(-1, MACAQUE.n_landmarks, 2),
        np.array(visible, dtype=bool).reshape(-1, MACAQUE.n_landmarks),
        np.array(annotated, dtype=bool).reshape(-1, MACAQUE.n_landmarks),
        points3d, frame_ids,
    )  # fmt: skip


def amplification(labels: Labels) -> dict:
    """Labelled images over annotated images, and labelled landmarks over annotated ones."""
    annotated_images = int(labels.annotated.any(axis=1).sum())
    annotated_points = int(labels.annotated.sum())
    return {
        "annotated_images": annotated_images,
        "labelled_images": len(labels.frames),
        "image_amplification": len(labels.frames) / max(annotated_images, 1),
        "annotated_landmarks": annotated_points,
        "labelled_landmarks": int(labels.visible.sum()),
        "landmark_amplification": int(labels.visible.sum()) / max(annotated_points, 1),
    }
