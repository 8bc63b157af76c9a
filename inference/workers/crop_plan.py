"""Where to crop each view: the paper's crop around the animal's projected 3D position.

Given the animal's 3D centre and size (from the last pose, or from the foreground-mask
centroid when tracking is lost), each camera's crop is a square centred on the centre's
projection (distorted pixels) whose side is ``crop_scale * focal * extent_m / depth``:
inversely proportional to the animal's distance, so the animal fills the model's input
about as in training. With a last pose, the landmarks themselves are projected and the
crop is the model's training crop around them (``crop_scale`` times their extent, about
their centre), never smaller than the distance rule for the smallest animal: under
perspective a near limb can stick out of a box sized from the 3D extent alone. A camera
the animal is behind, or whose crop would lie mostly outside the image, cannot see the
animal and gets no crop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.geometry.camera import Camera
from inference.model.crops import CropBox

MIN_DEPTH_M = 0.1  # nearer than this the animal would be touching the lens
MIN_SIDE_PX = 16
DEFAULT_EXTENT_M = 0.7  # a macaque's larger extent when only its centroid is known
# The extent a live mask estimate is cropped with: the running background's centroid is
# 0.1-0.4 m from the animal's centre at acquisition (the background has partly learned a
# slow animal, and holds the ghost of where it was), and a 1.3 x 0.7 m crop about it held
# the whole animal in 44-64 % of views; at 1.2 m (0.78 m each side of the centre: a 0.7 m
# animal 0.43 m off) every view's crop held it. A crop that cuts the hindquarters off
# gives a first pose with them 0.4 m away, and the crops around that pose lock it in.
MASK_EXTENT_M = 1.2
MIN_EXTENT_M, MAX_EXTENT_M = (
    0.25,
    1.5,
)  # clip a pose's extent: a few stray landmarks must not blow the crop up


@dataclass(frozen=True)
class AnimalEstimate:
    """The animal's position for cropping: ``centre`` (3,) metres, ``extent_m`` its size,
    ``source`` "pose" (last published pose) or "masks" (foreground centroid)."""

    centre: np.ndarray
    extent_m: float
    source: str
    trigger_index: int
    points3d: np.ndarray | None = None  # (J, 3) the pose's landmarks, NaN where missing


def estimate_from_pose(
    points3d: np.ndarray, trigger_index: int, min_landmarks: int = 4
) -> AnimalEstimate | None:
    """The estimate of a pose's (13, 3) landmarks; None with fewer than ``min_landmarks`` finite."""
    points3d = np.asarray(points3d, dtype=np.float64).reshape(-1, 3)
    finite = points3d[np.all(np.isfinite(points3d), axis=-1)]
    if len(finite) < min_landmarks:
        return None
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    extent = float(np.clip(np.max(hi - lo), MIN_EXTENT_M, MAX_EXTENT_M))
    return AnimalEstimate((lo + hi) / 2.0, extent, "pose", trigger_index, finite)


def crop_window(camera: Camera, estimate: AnimalEstimate, crop_scale: float) -> CropBox | None:
    """The crop of ``camera`` for the animal, or None where the camera cannot see it."""
    centre_cam = camera.world_to_camera(estimate.centre[None])[0]
    depth = float(centre_cam[2])
    if not depth > MIN_DEPTH_M:
        return None
    u, v = camera.project(estimate.centre[None])[0]
    if not (np.isfinite(u) and np.isfinite(v)):
        return None
    side = max(MIN_SIDE_PX, round(crop_scale * camera.focal * estimate.extent_m / depth))
    if estimate.points3d is not None:
        in_front = camera.world_to_camera(estimate.points3d)[:, 2] > MIN_DEPTH_M
        uv = camera.project(estimate.points3d[in_front])
        uv = uv[np.all(np.isfinite(uv), axis=-1)]
        if len(uv):
            lo, hi = uv.min(axis=0), uv.max(axis=0)
            smallest = crop_scale * camera.focal * MIN_EXTENT_M / depth
            side = max(MIN_SIDE_PX, round(max(crop_scale * float(np.max(hi - lo)), smallest)))
            u, v = (lo + hi) / 2.0
    width, height = camera.size
    # At least a quarter of the crop's width and height must overlap the image.
    margin = side / 4.0
    if not (-side / 2.0 + margin <= u <= width - 1 + side / 2.0 - margin):
        return None
    if not (-side / 2.0 + margin <= v <= height - 1 + side / 2.0 - margin):
        return None
    x0 = int(np.floor(u + 0.5 - side / 2.0))
    y0 = int(np.floor(v + 0.5 - side / 2.0))
    return CropBox(x0, y0, int(side))


def plan_crops(
    cameras: Sequence[Camera], estimate: AnimalEstimate, crop_scale: float
) -> dict[str, CropBox]:
    """{camera name: crop box} for every camera that can see the animal."""
    boxes = {}
    for camera in cameras:
        box = crop_window(camera, estimate, crop_scale)
        if box is not None:
            boxes[camera.name] = box
    return boxes
