"""Geometric verification of annotations: leave-one-out reprojection per (view, landmark).

Each annotation is scored by triangulating its landmark from the *other* annotated views
of the same frame and reprojecting into its own: an annotation that took part in its own
fit pulls the point towards itself, so with three views a 15 px error reprojects as ~10
px, while left out it shows at full size. Per (frame, landmark) the worst annotation
above the threshold is flagged and left out, and the rest are scored again, until none
is above it or fewer than three annotations remain (two views cannot check each other).
An annotation left without a leave-one-out score is "unverifiable", never counted as
verified; :mod:`.followup` asks for the views that would make it verifiable.

The skeleton helps where views are few (:mod:`.skeleton_prior`): the animal's bone
lengths are measured on a first pass's verified landmarks, then join every leave-one-out
fit as soft constraints to the verified neighbours (a narrow pair of other views knows
little of the depth; a bone does), and test the 1-2 view landmarks leave-one-out cannot.
A two-view pair that disagrees (across its epipolar line, or its point breaking a bone)
is flagged both (``flag_pairs``), with a reason saying neither is known to be the wrong
one, unless the bones single out one of them. Each flag has a reason (:data:`REASONS`).

The threshold is an angle, like the triangulator's (``threshold_mrad``: milliradians,
i.e. pixels at a 1000 px focal length), so one default means the same on a 787 px and
a 1675 px lens; it is converted per camera to pixels with that camera's focal length.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inference.dataset.annotations import Annotations
from inference.dataset.skeleton_prior import (
    DEFAULT_BONE_SIGMAS,
    BoneLengths,
    check_bone_sigmas,
    check_skeleton,
    estimate_bone_lengths,
    neighbours,
    ray_consistent,
)
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE, Skeleton
from inference.geometry.triangulation import triangulate

# 10 px on the released OpenMonkeyStudio calibration (f ~ 787 px) is 12.7 mrad.
DEFAULT_THRESHOLD_MRAD = 12.5
CORRECTIONS_FORMAT = "oms-annotation-corrections"
ACTIONS = ("drop", "keep", "move")
# Every labelled annotation ends in one of these: passed a leave-one-out test, failed one,
# or had fewer than two other usable views to be tested against (never counted as verified).
STATUSES = ("verified", "flagged", "unverifiable")
# Why an annotation is flagged: outvoted by >= 2 other views; one of a two-view pair
# that disagrees (across the epipolar line), or whose point breaks a bone, where the
# geometry cannot tell which of the two is wrong; or by itself off the skeleton prior.
REASONS = ("leave-one-out", "pair disagrees", "pair off skeleton", "skeleton")
MIN_VIEWS = 3


@dataclass(frozen=True)
class Verification:
    """Per annotation (N, 13): ``error_px`` leave-one-out reprojection error, normalised by
    the geometry of the other views (see :func:`_loo`; NaN: not labelled or untested),
    ``threshold_px`` the threshold in that camera's pixels, ``flagged``, ``reprojected``
    (N, 13, 2) where the others put the landmark; and for a landmark left with exactly
    two annotations (which leave-one-out cannot test) ``pair_error_px``, the root sum of
    squares of both views' residuals of their two-view fit (chi with one degree of
    freedom in pixels of annotation noise; NaN elsewhere) and ``pair_disagrees`` where it
    is above the threshold: one of the two is wrong, which one the geometry cannot say.
    ``status`` (N, 13) one of :data:`STATUSES` per labelled annotation ("" elsewhere):
    "unverifiable" where fewer than :data:`MIN_VIEWS` unflagged annotations of its
    (frame, landmark) remain, so no leave-one-out test could pass it; ``views`` (N, 13) the
    number of annotations of its (frame, landmark), flagged ones included. ``reason``
    (N, 13) one of :data:`REASONS` per flagged annotation ("" elsewhere); ``bones`` the
    bone lengths the skeleton prior measured (None: prior off)."""

    error_px: np.ndarray
    threshold_px: np.ndarray
    flagged: np.ndarray
    reprojected: np.ndarray
    pair_error_px: np.ndarray
    pair_disagrees: np.ndarray
    status: np.ndarray
    views: np.ndarray
    reason: np.ndarray
    bones: BoneLengths | None = None

    @property
    def outvoted(self) -> np.ndarray:
        """Flagged by leave-one-out: other views agree without it. The other flags are
        doubts (a pair, a prior), which more views can settle."""
        return self.reason == "leave-one-out"

    @property
    def unverifiable(self) -> np.ndarray:
        return self.status == "unverifiable"

    @property
    def verified(self) -> np.ndarray:
        return self.status == "verified"


def _jacobians(rig: Rig, points3d: np.ndarray) -> np.ndarray:
    """(R, ..., 2, 3) pinhole Jacobians of every camera's projection at points (..., 3)
    (distortion left out: it changes the scale of a residual by a few per cent at most)."""
    out = np.empty((len(rig), *points3d.shape[:-1], 2, 3))
    for c, camera in enumerate(rig):
        local = camera.world_to_camera(points3d)
        z = local[..., 2:3]
        fx, fy = camera.matrix[0, 0], camera.matrix[1, 1]
        du = np.concatenate([np.ones_like(z), np.zeros_like(z), -local[..., :1] / z], -1) * fx
        dv = np.concatenate([np.zeros_like(z), np.ones_like(z), -local[..., 1:2] / z], -1) * fy
        out[c] = np.stack([du, dv], axis=-2) / z[..., None] @ camera.rotation
    return out


def _loo(annotations: Annotations, rig: Rig, usable: np.ndarray, prior=None):
    """Leave-one-out errors (N, 13) and reprojections (N, 13, 2) over the ``usable`` points.

    The error is the residual normalised by the geometry: with annotation noise sigma in
    every view, the residual's covariance is sigma^2 (I + J_v H^-1 J_v^T), H = sum over
    the other views of J^T J; the error reported is sqrt(r^T (I + J_v H^-1 J_v^T)^-1 r),
    the residual in pixels of one annotation's noise. A raw residual would punish a view
    for a badly conditioned pair of others; this one does not.

    ``prior`` (positions (N, 13, K, 3), lengths (N, 13, K), weights (N, 13, K)): bones to
    verified neighbours as soft constraints on the others' fit, weight = (noise px /
    bone spread m)^2 (0: none); they add what the other views know least, the depth
    along a narrow baseline (see :func:`_bone_prior`).
    """
    n = len(annotations.frames)
    view_of = rig.indices_of(list(annotations.cameras))
    frames = np.unique(annotations.frames)
    row_of = {f: i for i, f in enumerate(frames)}
    frame_row = np.array([row_of[f] for f in annotations.frames], dtype=int)
    points = np.where(usable[..., None], annotations.points, np.nan)
    full = np.full((len(frames), len(rig), MACAQUE.n_landmarks, 2), np.nan)
    full[frame_row, view_of] = points
    variants = full[frame_row].copy()  # (N, R, 13, 2): each annotation's frame without it
    variants[np.arange(n), view_of] = np.nan
    result = triangulate(variants, rig, mode="dlt")
    reprojected = np.full((n, MACAQUE.n_landmarks, 2), np.nan)
    for v in np.unique(view_of):
        rows = view_of == v
        reprojected[rows] = rig[int(v)].project(result.points3d[rows])
    others = np.isfinite(variants[..., 0])  # (N, R, 13)
    jac = _jacobians(rig, np.nan_to_num(result.points3d, nan=0.0))  # (R, N, 13, 2, 3)
    jac = np.nan_to_num(jac)
    weights = np.moveaxis(others, 1, 0)[..., None, None]  # (R, N, 13, 1, 1)
    h = np.sum(np.swapaxes(jac, -1, -2) @ jac * weights, axis=0)  # (N, 13, 3, 3)
    h += np.eye(3) * 1e-9
    if prior is not None:
        points3d, h = _with_bones(result.points3d, h, *prior)
        for v in np.unique(view_of):
            rows = view_of == v
            reprojected[rows] = rig[int(v)].project(points3d[rows])
    own = jac[view_of, np.arange(n)]  # (N, 13, 2, 3)
    cov = np.eye(2) + own @ np.linalg.solve(h, np.swapaxes(own, -1, -2))
    residual = points - reprojected
    safe = np.where(np.isfinite(residual), residual, 0.0)
    d2 = np.einsum("...i,...i->...", safe, np.linalg.solve(cov, safe[..., None])[..., 0])
    error = np.sqrt(np.maximum(d2, 0.0))
    error[(others.sum(axis=1) < 2) | ~usable | ~np.isfinite(residual[..., 0])] = np.nan
    return error, reprojected


def _with_bones(x0, h, where, length, weight, iterations=3):
    """The others' fit (N, 13, 3) with information h (N, 13, 3, 3) moved to also keep its
    bones (Gauss-Newton on |x - x0|_h^2 + sum weight (|x - where| - length)^2); returns the
    point and the information with the bones' added."""
    active = (weight > 0) & np.all(np.isfinite(where), axis=-1) & np.isfinite(x0[..., None, 0])
    w = np.where(active, weight, 0.0)
    where = np.where(active[..., None], where, 0.0)
    start = np.nan_to_num(x0)
    x, total = start.copy(), h
    for _ in range(iterations):
        diff = x[..., None, :] - where  # (N, 13, K, 3)
        d = np.maximum(np.linalg.norm(diff, axis=-1), 1e-9)
        u = diff / d[..., None]
        total = h + np.einsum("...k,...ki,...kj->...ij", w, u, u)
        grad = (h @ (x - start)[..., None])[..., 0] + np.einsum("...k,...ki->...i", w * (d - length), u)
        x = x - np.linalg.solve(total, grad[..., None])[..., 0]
    x[~np.isfinite(x0[..., 0])] = np.nan
    return x, total


def _bone_prior(annotations, bones: BoneLengths, frame_ids, points, sigma_px):
    """(positions (N, 13, K, 3), lengths (N, 13, K), weights (N, 13, K)) of each
    annotation's landmark's verified neighbours in its frame (K: the most bones a landmark
    has), weight (sigma_px / bone spread)^2: a bone as sure as its measured spread."""
    skeleton = bones.skeleton
    row = np.searchsorted(frame_ids, annotations.frames)
    per = [[] for _ in range(skeleton.n_landmarks)]
    for e, (a, b) in enumerate(skeleton.edges):
        if np.isfinite(bones.length_m[e]) and bones.scale_m[e] > 0:
            per[a].append((b, e))
            per[b].append((a, e))
    k = max(1, max(len(p) for p in per))
    n = len(annotations.frames)
    where = np.full((n, skeleton.n_landmarks, k, 3), np.nan)
    length = np.zeros((n, skeleton.n_landmarks, k))
    weight = np.zeros((n, skeleton.n_landmarks, k))
    if not np.isfinite(sigma_px):
        return where, length, weight
    for j, pairs in enumerate(per):
        for slot, (other, e) in enumerate(pairs):
            where[:, j, slot] = points[row, other]
            length[:, j, slot] = bones.length_m[e]
            weight[:, j, slot] = (sigma_px / bones.scale_m[e]) ** 2
    return where, length, weight


def _greedy_flags(annotations, rig, labelled, threshold_px, prior=None):
    """Flag the worst annotation above the threshold per (frame, landmark), rescore
    without it, until none is above: (flagged, last errors, last reprojections)."""
    flagged = np.zeros_like(labelled)
    keys = annotations.frames[:, None] * MACAQUE.n_landmarks + np.arange(MACAQUE.n_landmarks)
    while True:
        error, reprojected = _loo(annotations, rig, labelled & ~flagged, prior)
        ratio = np.where(np.isfinite(error), error / threshold_px, 0.0)
        over = ratio > 1.0
        if not over.any():
            return flagged, error, reprojected
        # flag only the worst of each (frame, landmark), then rescore without it
        order = np.lexsort((-ratio[over], keys[over]))
        rows, cols = np.nonzero(over)
        first = np.unique(keys[over][order], return_index=True)[1]
        flagged[rows[order][first], cols[order][first]] = True


def verify_annotations(
    annotations: Annotations,
    rig: Rig,
    *,
    threshold_mrad: float = DEFAULT_THRESHOLD_MRAD,
    flag_pairs: bool = True,
    skeleton: Skeleton | None = MACAQUE,
    bone_sigmas: float = DEFAULT_BONE_SIGMAS,
    bones_in_loo: bool = True,
) -> Verification:
    """Leave-one-out scores and flags of every annotation; see the module docstring.

    ``flag_pairs``: a two-view pair that disagrees (or whose point breaks a bone) with no
    way to tell which of the two is wrong gets both flagged ("pair disagrees", "pair off
    skeleton"); False leaves them unverifiable, reported in ``pair_disagrees`` only.
    ``skeleton``: the annotations' skeleton for the bone-length prior on 1-2 view
    landmarks (:mod:`.skeleton_prior`; None: off); ``bone_sigmas`` its tolerance in
    robust standard deviations of the measured bone lengths."""
    if not threshold_mrad > 0:
        raise ValueError(f"threshold_mrad must be > 0, got {threshold_mrad!r}")
    check_bone_sigmas(bone_sigmas)
    if skeleton is not None:
        check_skeleton(skeleton, MACAQUE.landmarks)
    for name in set(annotations.cameras):
        if name not in rig.names:
            raise ValueError(f"annotations name camera {name!r}, which the rig does not have")
    focal = rig.focal_lengths[rig.indices_of(list(annotations.cameras))]
    threshold_px = np.repeat((threshold_mrad * focal / 1000.0)[:, None], MACAQUE.n_landmarks, 1)
    labelled = np.all(np.isfinite(annotations.points), axis=-1)
    flagged, error, reprojected = _greedy_flags(annotations, rig, labelled, threshold_px)
    prior = None
    if skeleton is not None and bones_in_loo:
        # the bones measured on this first pass's verified landmarks join the others' fits
        verified = labelled & ~flagged & np.isfinite(error)
        frame_ids, points = verified_points(annotations, rig, verified)
        bones = estimate_bone_lengths(points, skeleton)
        sigma_px = _noise_px(error[verified])
        prior = _bone_prior(annotations, bones, frame_ids, points, sigma_px)
        flagged, error, reprojected = _greedy_flags(annotations, rig, labelled, threshold_px, prior)
    # a flagged annotation's own score: against the fit of the unflagged rest
    final_error, final_reproj = _score_flagged(
        annotations, rig, labelled, flagged, error, reprojected, prior
    )
    pair = _pair_errors(annotations, rig, labelled & ~flagged)
    disagrees = np.nan_to_num(pair / threshold_px, nan=0.0) > 1.0
    # a usable annotation without a final leave-one-out score had < 2 other usable views
    status = np.full(labelled.shape, "", dtype="<U12")
    status[labelled] = "unverifiable"
    status[labelled & ~flagged & np.isfinite(error)] = "verified"
    reason = np.full(labelled.shape, "", dtype="<U17")
    reason[flagged] = "leave-one-out"
    bones, settled = None, np.zeros_like(labelled)
    if skeleton is not None:
        bones, settled = _skeleton_flags(annotations, rig, skeleton, bone_sigmas, status,
                                         disagrees, threshold_px, reason, flag_pairs)  # fmt: skip
    if flag_pairs:
        # a pair whose culprit the skeleton found leaves the other one unverifiable
        reason[disagrees & (reason == "") & ~settled] = "pair disagrees"
    status[reason != ""] = "flagged"
    views = view_counts(annotations, labelled)
    return Verification(
        final_error, threshold_px, reason != "", final_reproj, pair, disagrees, status, views,
        reason, bones,
    )  # fmt: skip


def _noise_px(scores: np.ndarray) -> float:
    """Annotation noise sigma (px) from verified leave-one-out scores: a score is the
    residual in units of one annotation's noise, so its square is sigma^2 chi^2(2),
    median 2 ln 2 sigma^2 (robust to the few errors that passed)."""
    scores = scores[np.isfinite(scores)]
    if len(scores) == 0:
        return float("nan")
    return float(np.sqrt(np.median(scores**2) / (2 * np.log(2))))


def verified_points(annotations: Annotations, rig: Rig, verified: np.ndarray):
    """(frame ids (F,), points (F, 13, 3)) triangulated from the verified annotations
    (NaN where a landmark has fewer than :data:`MIN_VIEWS` of them)."""
    view_of = rig.indices_of(list(annotations.cameras))
    frame_ids, row = np.unique(annotations.frames, return_inverse=True)
    full = np.full((len(frame_ids), len(rig), MACAQUE.n_landmarks, 2), np.nan)
    full[row, view_of] = np.where(verified[..., None], annotations.points, np.nan)
    points = triangulate(full, rig, mode="dlt").points3d
    points[np.isfinite(full[..., 0]).sum(axis=1) < MIN_VIEWS] = np.nan
    return frame_ids, points


def _skeleton_flags(annotations, rig, skeleton, bone_sigmas, status, disagrees, threshold_px,
                    reason, flag_pairs):  # fmt: skip
    """The bone-length prior on the unverifiable annotations of 1-2 usable views; writes
    ``reason`` in place ("skeleton": this one is off; "pair off skeleton": the pair's point
    is, and neither alone shows which, if ``flag_pairs``). Returns the bone lengths it
    measured and (N, 13) the other annotations of pairs whose culprit it found."""
    frame_ids, points = verified_points(annotations, rig, status == "verified")
    bones = estimate_bone_lengths(points, skeleton)
    usable = (status == "verified") | (status == "unverifiable")
    settled = np.zeros(status.shape, dtype=bool)
    for f, frame in enumerate(frame_ids):
        rows = np.flatnonzero(annotations.frames == frame)
        for j in np.flatnonzero((status[rows] == "unverifiable").any(axis=0)):
            mine = rows[usable[rows, j]]
            if not 1 <= len(mine) <= 2:
                continue
            where, length, tol = neighbours(bones, int(j), points[f], bone_sigmas)
            if len(where) == 0:
                continue
            views = [(annotations.cameras[i], annotations.points[i, j], threshold_px[i, j])
                     for i in mine]  # fmt: skip
            if len(mine) == 2 and not disagrees[mine[0], j] and ray_consistent(rig, views, where, length, tol):
                continue
            if len(mine) == 1:
                if not ray_consistent(rig, views, where, length, tol):
                    reason[mine[0], j] = "skeleton"
                continue
            # the pair fails (across its epipolar line or off a bone): is one of them off alone?
            alone = np.array([ray_consistent(rig, [v], where, length, tol) for v in views])
            if alone.sum() == 1:
                reason[mine[~alone][0], j] = "skeleton"
                settled[mine[alone][0], j] = True
            elif flag_pairs and not disagrees[mine[0], j]:
                reason[mine, j] = "pair off skeleton"
    return bones, settled


def view_counts(annotations: Annotations, usable: np.ndarray) -> np.ndarray:
    """(N, 13): for each annotation, how many ``usable`` annotations its (frame, landmark) has."""
    _, row = np.unique(annotations.frames, return_inverse=True)
    total = np.zeros((row.max() + 1 if len(row) else 0, MACAQUE.n_landmarks), dtype=int)
    np.add.at(total, row, usable.astype(int))
    return total[row]


def summary(verification: Verification) -> dict:
    """Counts per status, overall and by the number of views of the (frame, landmark)."""
    labelled = verification.status != ""
    out = {s: int((verification.status == s).sum()) for s in STATUSES}
    out["annotations"] = int(labelled.sum())
    out["flagged_by_reason"] = {r: int((verification.reason == r).sum()) for r in REASONS}
    if verification.bones is not None:
        out["bones"] = verification.bones.as_dict()
    by_views = {}
    for n in np.unique(verification.views[labelled]):
        here = labelled & (verification.views == n)
        by_views[str(int(n))] = {s: int((verification.status[here] == s).sum()) for s in STATUSES}
    out["by_views"] = by_views
    return out


def _pair_errors(annotations: Annotations, rig: Rig, usable: np.ndarray) -> np.ndarray:
    """(N, 13) two-view consistency of landmarks with exactly two usable annotations."""
    view_of = rig.indices_of(list(annotations.cameras))
    frame_ids, row = np.unique(annotations.frames, return_inverse=True)
    full = np.full((len(frame_ids), len(rig), MACAQUE.n_landmarks, 2), np.nan)
    full[row, view_of] = np.where(usable[..., None], annotations.points, np.nan)
    count = np.isfinite(full[..., 0]).sum(axis=1)  # (F, 13)
    two = count[row] == 2  # (N, 13)
    out = np.full(usable.shape, np.nan)
    if not (two & usable).any():
        return out
    fit = triangulate(np.where((count == 2)[:, None, :, None], full, np.nan), rig, mode="dlt")
    residual = np.full(usable.shape, np.nan)
    for v in np.unique(view_of):
        rows = view_of == v
        projected = rig[int(v)].project(fit.points3d[row[rows]])
        residual[rows] = np.sum((projected - annotations.points[rows]) ** 2, axis=-1)
    residual[~(two & usable)] = 0.0
    total = np.zeros((len(frame_ids), MACAQUE.n_landmarks))
    np.add.at(total, row, residual)
    out[two & usable] = np.sqrt(total[row])[two & usable]
    return out


def _score_flagged(annotations, rig, labelled, flagged, error, reprojected, prior=None):
    """Flagged annotations scored against the triangulation of the unflagged views: each
    flagged one is added back alone (one pass per round of flags of a landmark)."""
    error, reprojected = error.copy(), reprojected.copy()
    clean = labelled & ~flagged
    remaining = flagged.copy()
    while remaining.any():
        # one flagged annotation per (frame, landmark) at a time keeps the others out of its fit
        keys = annotations.frames[:, None] * MACAQUE.n_landmarks + np.arange(MACAQUE.n_landmarks)
        rows, cols = np.nonzero(remaining)
        first = np.unique(keys[rows, cols], return_index=True)[1]
        batch = np.zeros_like(remaining)
        batch[rows[first], cols[first]] = True
        e, r = _loo(annotations, rig, clean | batch, prior)
        error[batch], reprojected[batch] = e[batch], r[batch]
        remaining &= ~batch
    return error, reprojected


def write_report(path: Path, annotations: Annotations, verification: Verification) -> int:
    """CSV, one row per labelled (image, landmark); returns the number of rows."""
    rows = 0
    with Path(path).open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(["frame", "camera", "landmark", "x_px", "y_px", "loo_error_px",
                      "threshold_px", "flagged", "reprojected_x_px", "reprojected_y_px",
                      "pair_error_px", "pair_disagrees", "views", "status", "reason"])  # fmt: skip
        for i, (frame, camera) in enumerate(
            zip(annotations.frames, annotations.cameras, strict=True)
        ):
            for j, name in enumerate(MACAQUE.landmarks):
                x, y = annotations.points[i, j]
                if not np.isfinite(x):
                    continue
                e = verification.error_px[i, j]
                rx, ry = verification.reprojected[i, j]
                pe = verification.pair_error_px[i, j]
                out.writerow([int(frame), camera, name, f"{x:.2f}", f"{y:.2f}",
                              "" if np.isnan(e) else f"{e:.2f}", f"{verification.threshold_px[i, j]:.2f}",
                              int(verification.flagged[i, j]),
                              "" if np.isnan(rx) else f"{rx:.2f}", "" if np.isnan(ry) else f"{ry:.2f}",
                              "" if np.isnan(pe) else f"{pe:.2f}", int(verification.pair_disagrees[i, j]),
                              int(verification.views[i, j]), verification.status[i, j],
                              verification.reason[i, j]])  # fmt: skip
                rows += 1
    return rows


def corrections_template(annotations: Annotations, verification: Verification) -> dict:
    """The corrections file written beside the report: one entry per flagged annotation,
    ``action`` "drop" (the default: left out), which the annotator may change to "keep"
    (use it as labelled) or "move" with ``xy`` (full-frame pixels of the right place),
    and ``reason`` (:data:`REASONS`): "pair disagrees" and "pair off skeleton" flag both
    annotations of a two-view pair, neither known to be the wrong one (look at both, keep
    the right one). A disagreeing pair left unflagged (``flag_pairs=False``) gets entries
    with ``action`` "keep" and reason "two views disagree"."""
    entries = []
    for i, j in zip(*np.nonzero(verification.flagged | verification.pair_disagrees), strict=True):
        flagged = bool(verification.flagged[i, j])
        pair = verification.reason[i, j] in ("pair disagrees", "pair off skeleton")
        score = verification.pair_error_px[i, j] if pair or not flagged else verification.error_px[i, j]
        entries.append({
            "frame": int(annotations.frames[i]), "camera": annotations.cameras[i],
            "landmark": MACAQUE.landmarks[j], "action": "drop" if flagged else "keep",
            "reason": str(verification.reason[i, j]) if flagged else "two views disagree",
            "xy": [float(v) for v in annotations.points[i, j]],
            "error_px": None if np.isnan(score) else round(float(score), 2),
        })  # fmt: skip
    return {"format": CORRECTIONS_FORMAT, "version": 1, "corrections": entries}


def apply_corrections(
    annotations: Annotations, verification_flags: np.ndarray | None, corrections: dict, source: str
) -> Annotations:
    """The annotations to propagate: flagged ones left out unless a correction keeps or
    moves them; corrections may also drop or move unflagged ones. ``source`` names the
    corrections file in errors."""
    if not isinstance(corrections, dict) or corrections.get("format") != CORRECTIONS_FORMAT:
        raise ValueError(f"{source}: format must be {CORRECTIONS_FORMAT!r}")
    points = annotations.points.copy()
    drop = (
        np.zeros(points.shape[:2], dtype=bool)
        if verification_flags is None
        else verification_flags.copy()
    )
    index = {
        (int(f), c): i
        for i, (f, c) in enumerate(zip(annotations.frames, annotations.cameras, strict=True))
    }
    for k, entry in enumerate(corrections.get("corrections", [])):
        where = f"{source}: corrections[{k}]"
        try:
            key = (int(entry["frame"]), str(entry["camera"]))
            landmark, action = str(entry["landmark"]), entry.get("action", "drop")
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: needs frame, camera and landmark") from None
        if key not in index:
            raise ValueError(f"{where}: no annotation of frame {key[0]} in camera {key[1]!r}")
        if landmark not in MACAQUE.landmarks:
            raise ValueError(f"{where}: unknown landmark {landmark!r}")
        if action not in ACTIONS:
            raise ValueError(f"{where}: action must be one of {', '.join(ACTIONS)}, got {action!r}")
        i, j = index[key], MACAQUE.index(landmark)
        if action == "drop":
            drop[i, j] = True
        elif action == "keep":
            drop[i, j] = False
        else:
            xy = np.asarray(entry.get("xy", []), dtype=np.float64)
            if xy.shape != (2,) or not np.all(np.isfinite(xy)):
                raise ValueError(f"{where}: action 'move' needs xy, two finite numbers")
            points[i, j], drop[i, j] = xy, False
    points[drop] = np.nan
    return Annotations(annotations.frames.copy(), annotations.cameras, points, annotations.asked)


def load_corrections(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such corrections file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
