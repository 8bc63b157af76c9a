"""Follow-up annotation round: more views for the landmarks verification could not test.

Leave-one-out needs two other views, so a (keyframe, landmark) with fewer than
:data:`~.verification.MIN_VIEWS` usable (unflagged) annotations stays "unverifiable":
with 4 proposed views about a third of all annotations are of landmarks that only one
or two of them see (the limbs hide each other), and a 3-view landmark with one flagged
annotation leaves its other two untested. After the first round the pose is roughly
known, so the follow-up can ask exactly where it helps: landmarks with two or more usable
annotations are triangulated; one with a single annotation is placed on its ray where
the ray passes nearest the pose's centre. A camera is a candidate for a landmark when it
has no annotation of that frame yet, the landmark lies in front of it and inside the crop
(the proposals' crop, 1 m wide, about the pose's centre, with a margin), it is not
hidden by the body model's capsules, and the camera's direction is at least
:data:`MIN_ANGLE_DEG` from every view that annotates it already (a near-duplicate view
tests nothing), and nearer in angle to a view that labelled it than to one of the
frame's views that did not (those found it hidden). Per frame the candidate worth most
is asked for first, a short landmark worth 1 once the new view is
:data:`FULL_SPREAD_DEG` from its annotated views (less, in proportion, when nearer: a
narrow baseline hides an error along the epipolar line), until every short landmark has
its views (plus ``spare``: a requested view may still find it hidden, by furniture the
body model does not know) or no candidate covers one. The images ask only for their
landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.dataset.annotations import Annotations
from inference.dataset.propagation import occluded
from inference.dataset.proposals import MARGIN_FRACTION, crop_box_for
from inference.dataset.skeleton_prior import BoneLengths, neighbours
from inference.dataset.verification import MIN_VIEWS, Verification
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation import triangulate
from inference.model.crops import CropBox

MIN_ANGLE_DEG = 10.0
FULL_SPREAD_DEG = 45.0
DEFAULT_SPARE = 1  # one view beyond the need: a quarter of the asked views find the landmark hidden


@dataclass(frozen=True)
class FollowUpRequest:
    """One more image to annotate: ``frame`` of ``camera``, cut out by ``crop``, asking
    for ``landmarks`` (names)."""

    frame: int
    camera: str
    crop: CropBox
    landmarks: tuple[str, ...]


def _rays(annotations: Annotations, rig: Rig, rows: np.ndarray, j: int):
    """(origins (n, 3), unit directions (n, 3)) of landmark j in the annotations ``rows``."""
    origins, directions = [], []
    for i in rows:
        camera = rig[annotations.cameras[i]]
        xy = camera.undistort(annotations.points[i, j][None])[0]
        d = camera.rotation.T @ np.array([xy[0], xy[1], 1.0])
        origins.append(camera.center)
        directions.append(d / np.linalg.norm(d))
    return np.array(origins), np.array(directions)


def _towards(rig: Rig, cameras: list[str], which: np.ndarray, pose: np.ndarray) -> list:
    """Per landmark j, unit directions (n, 3) from it to the ``cameras`` where ``which[:, j]``."""
    out = []
    for j in range(MACAQUE.n_landmarks):
        d = rig.centers[rig.indices_of([c for c, w in zip(cameras, which[:, j], strict=True) if w])]
        d = d.reshape(-1, 3) - pose[j]
        out.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return out


def _bone_depth(origin, direction, pose, bones: BoneLengths, j: int, guess: float):
    """The depth along a 1-view landmark's ray that keeps its bones to the placed
    neighbours (chi-square in units of each bone's spread within 1 of its least), the one
    nearest ``guess`` where several do (a ray crosses a bone's sphere twice); None: no bone."""
    where, length, spread = neighbours(bones, j, pose, 1.0)
    if len(where) == 0:
        return None
    along = (where - origin) @ direction
    t = np.linspace(max(float(np.min(along - length)), 1e-3), float(np.max(along + length)), 512)
    points = origin + t[:, None] * direction
    distance = np.linalg.norm(points[:, None] - where[None], axis=-1)
    cost = np.sum(((distance - length) / np.maximum(spread, 1e-6)) ** 2, axis=1)
    good = t[cost <= cost.min() + 1.0]
    return float(good[np.argmin(np.abs(good - guess))])


def _frame_pose(annotations, rig, rows, usable, bones=None):
    """(13, 3) rough pose of one frame (NaN: not annotated) and its centre (3,) or None;
    a 1-view landmark is put on its ray at the depth its bones (``bones``) want, or else
    where the ray passes nearest the centre."""
    names = [annotations.cameras[i] for i in rows]
    points = np.where(usable[rows][..., None], annotations.points[rows], np.nan)
    pose = triangulate(points, rig, camera_names=names, mode="dlt").points3d  # (13, 3)
    count = usable[rows].sum(axis=0)
    pose[count < 2] = np.nan
    fitted = np.all(np.isfinite(pose), axis=-1)
    if not fitted.any():
        return pose, None
    centre = pose[fitted].mean(axis=0)
    placed = pose.copy()  # neighbours of 1-view landmarks: the triangulated ones only
    for j in np.flatnonzero(count == 1):
        origin, direction = _rays(annotations, rig, rows[usable[rows, j]], int(j))
        t = max(float((centre - origin[0]) @ direction[0]), 0.0)
        if bones is not None:
            t = _bone_depth(origin[0], direction[0], placed, bones, int(j), t) or t
        pose[j] = origin[0] + t * direction[0]
    return pose, centre


def propose_followup(
    annotations: Annotations,
    verification: Verification,
    rig: Rig,
    *,
    min_views: int = MIN_VIEWS,
    spare: int = DEFAULT_SPARE,
    max_images_per_frame: int | None = None,
    asked: np.ndarray | None = None,
) -> list[FollowUpRequest]:
    """The images to ask for so that every (frame, landmark) annotated in at least one
    usable view reaches ``min_views`` usable annotations; see the module docstring.

    ``asked`` (N, 13): the landmarks each image asked for (default: the annotations' own
    ``asked``, recorded at import from the task). Only an image that asked for a landmark
    and did not get it says the landmark is hidden from there."""
    if not 2 <= min_views <= len(rig):
        raise ValueError(f"min_views must be within 2..{len(rig)}, got {min_views!r}")
    if spare < 0:
        raise ValueError(f"spare must be >= 0, got {spare!r}")
    if max_images_per_frame is not None and max_images_per_frame < 1:
        raise ValueError(f"max_images_per_frame must be >= 1, got {max_images_per_frame!r}")
    if verification.flagged.shape != annotations.points.shape[:2]:
        raise ValueError("the verification is of other annotations (shapes differ)")
    labelled = np.all(np.isfinite(annotations.points), axis=-1)
    if asked is None:
        looked = annotations.asked_mask
    else:
        looked = np.asarray(asked, dtype=bool)
        if looked.shape != labelled.shape:
            raise ValueError(f"asked must be (images, landmarks) {labelled.shape}, got {looked.shape}")
    # only an outvoted annotation is known wrong; a flagged pair or a 1-view annotation off
    # the skeleton prior is a doubt that the views asked for here will settle
    usable = labelled & ~verification.outvoted
    min_cos = np.cos(np.radians(MIN_ANGLE_DEG))
    requests: list[FollowUpRequest] = []
    for frame in np.unique(annotations.frames):
        rows = np.flatnonzero(annotations.frames == frame)
        count = usable[rows].sum(axis=0)
        need = np.where((count >= 1) & (count < min_views), min_views - count + spare, 0)
        if not need.any():
            continue
        pose, centre = _frame_pose(annotations, rig, rows, usable, verification.bones)
        if centre is None:
            continue  # nothing triangulated: no depth to place the landmarks at
        taken = {annotations.cameras[i] for i in rows}
        cams = [annotations.cameras[i] for i in rows]
        seen_from = _towards(rig, cams, usable[rows], pose)
        # views that labelled it (flagged ones too: they saw something) and views that did not
        labelled_from = _towards(rig, cams, labelled[rows], pose)
        # views that asked for it and did not get it (a follow-up image not asking says nothing)
        hidden_from = _towards(rig, cams, looked[rows] & ~labelled[rows], pose)
        short = np.flatnonzero(need)
        candidates, covers, spread, boxes, towards = [], [], [], [], []
        for camera in rig:
            if camera.name in taken:
                continue
            box = crop_box_for(centre, camera)
            uv = camera.project(pose[short])
            lo = np.array([box.x0, box.y0]) + MARGIN_FRACTION * box.side
            hi = np.array([box.x0, box.y0]) + (1 - MARGIN_FRACTION) * box.side
            w, h = camera.size
            inside = np.all((uv >= lo) & (uv < hi) & (uv >= 0) & (uv < [w, h]), axis=-1)
            direction = camera.center - pose[short]
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            cosines = [
                float((seen_from[j] @ d).max()) if len(seen_from[j]) else -1.0
                for j, d in zip(short, direction, strict=True)
            ]
            apart = np.array(cosines) < min_cos
            # nearer (in angle) to a view that labelled it than to one that found it hidden
            near_seen = np.array([
                (labelled_from[j] @ d).max() > ((hidden_from[j] @ d).max() if len(hidden_from[j]) else -1.0)
                for j, d in zip(short, direction, strict=True)
            ])  # fmt: skip
            ok = inside & apart & near_seen & ~occluded(camera.center, pose)[short]
            if ok.any():
                candidates.append(camera.name)
                covers.append(ok)
                spread.append(np.arccos(np.clip(cosines, -1.0, 1.0)))
                boxes.append(box)
                towards.append(direction)
        remaining = need[short].copy()
        asked = 0
        covers_arr = np.array(covers).reshape(-1, len(short))
        spread_arr = np.array(spread).reshape(-1, len(short))
        towards_arr = np.array(towards).reshape(-1, len(short), 3)
        free = np.ones(len(candidates), dtype=bool)
        while remaining.any() and free.any():
            if max_images_per_frame is not None and asked >= max_images_per_frame:
                break
            useful = covers_arr & (remaining > 0) & free[:, None]
            n_covered = useful.sum(axis=1)
            if n_covered.max() == 0:
                break
            # a landmark counts fully once the new view is FULL_SPREAD_DEG from its annotated ones
            worth = np.minimum(spread_arr / np.radians(FULL_SPREAD_DEG), 1.0)
            score = np.where(useful, worth, 0.0).sum(axis=1)
            c = int(np.argmax(np.where(free, score, -1.0)))
            names = tuple(MACAQUE.landmarks[j] for j in short[useful[c]])
            requests.append(FollowUpRequest(int(frame), candidates[c], boxes[c], names))
            remaining[useful[c]] -= 1
            free[c] = False
            # the new view counts as annotated: a candidate too close to it covers none of its landmarks
            close = np.einsum("csk,sk->cs", towards_arr, towards_arr[c]) >= min_cos
            covers_arr &= ~(close & useful[c])
            asked += 1
    return requests
