"""Geometric verification of annotations: leave-one-out reprojection per (view, landmark).

Each annotation is scored by triangulating its landmark from the *other* annotated views
of the same frame and reprojecting into its own: an annotation that took part in its own
fit pulls the point towards itself, so with three views a 15 px error reprojects as ~10
px, while left out it shows at full size. Per (frame, landmark) the worst annotation
above the threshold is flagged and left out, and the rest are scored again, until none
is above it or fewer than three annotations remain (two views cannot check each other).
An annotation left without a leave-one-out score is "unverifiable", never counted as
verified; :mod:`.followup` asks for the views that would make it verifiable.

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
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.triangulation import triangulate

# 10 px on the released OpenMonkeyStudio calibration (f ~ 787 px) is 12.7 mrad.
DEFAULT_THRESHOLD_MRAD = 12.5
CORRECTIONS_FORMAT = "oms-annotation-corrections"
ACTIONS = ("drop", "keep", "move")
# Every labelled annotation ends in one of these: passed a leave-one-out test, failed one,
# or had fewer than two other usable views to be tested against (never counted as verified).
STATUSES = ("verified", "flagged", "unverifiable")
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
    number of annotations of its (frame, landmark), flagged ones included."""

    error_px: np.ndarray
    threshold_px: np.ndarray
    flagged: np.ndarray
    reprojected: np.ndarray
    pair_error_px: np.ndarray
    pair_disagrees: np.ndarray
    status: np.ndarray
    views: np.ndarray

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


def _loo(annotations: Annotations, rig: Rig, usable: np.ndarray):
    """Leave-one-out errors (N, 13) and reprojections (N, 13, 2) over the ``usable`` points.

    The error is the residual normalised by the geometry: with annotation noise sigma in
    every view, the residual's covariance is sigma^2 (I + J_v H^-1 J_v^T), H = sum over
    the other views of J^T J; the error reported is sqrt(r^T (I + J_v H^-1 J_v^T)^-1 r),
    the residual in pixels of one annotation's noise. A raw residual would punish a view
    for a badly conditioned pair of others; this one does not.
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
    own = jac[view_of, np.arange(n)]  # (N, 13, 2, 3)
    cov = np.eye(2) + own @ np.linalg.solve(h, np.swapaxes(own, -1, -2))
    residual = points - reprojected
    safe = np.where(np.isfinite(residual), residual, 0.0)
    d2 = np.einsum("...i,...i->...", safe, np.linalg.solve(cov, safe[..., None])[..., 0])
    error = np.sqrt(np.maximum(d2, 0.0))
    error[(others.sum(axis=1) < 2) | ~usable | ~np.isfinite(residual[..., 0])] = np.nan
    return error, reprojected


def verify_annotations(
    annotations: Annotations, rig: Rig, *, threshold_mrad: float = DEFAULT_THRESHOLD_MRAD
) -> Verification:
    """Leave-one-out scores and flags of every annotation; see the module docstring."""
    if not threshold_mrad > 0:
        raise ValueError(f"threshold_mrad must be > 0, got {threshold_mrad!r}")
    for name in set(annotations.cameras):
        if name not in rig.names:
            raise ValueError(f"annotations name camera {name!r}, which the rig does not have")
    focal = rig.focal_lengths[rig.indices_of(list(annotations.cameras))]
    threshold_px = np.repeat((threshold_mrad * focal / 1000.0)[:, None], MACAQUE.n_landmarks, 1)
    labelled = np.all(np.isfinite(annotations.points), axis=-1)
    flagged = np.zeros_like(labelled)
    keys = annotations.frames[:, None] * MACAQUE.n_landmarks + np.arange(MACAQUE.n_landmarks)
    while True:
        error, reprojected = _loo(annotations, rig, labelled & ~flagged)
        ratio = np.where(np.isfinite(error), error / threshold_px, 0.0)
        over = ratio > 1.0
        if not over.any():
            break
        # flag only the worst of each (frame, landmark), then rescore without it
        order = np.lexsort((-ratio[over], keys[over]))
        rows, cols = np.nonzero(over)
        first = np.unique(keys[over][order], return_index=True)[1]
        flagged[rows[order][first], cols[order][first]] = True
    # a flagged annotation's own score: against the fit of the unflagged rest
    final_error, final_reproj = _score_flagged(
        annotations, rig, labelled, flagged, error, reprojected
    )
    pair = _pair_errors(annotations, rig, labelled & ~flagged)
    disagrees = np.nan_to_num(pair / threshold_px, nan=0.0) > 1.0
    # a usable annotation without a final leave-one-out score had < 2 other usable views
    status = np.full(labelled.shape, "", dtype="<U12")
    status[labelled] = "unverifiable"
    status[labelled & ~flagged & np.isfinite(error)] = "verified"
    status[flagged] = "flagged"
    views = view_counts(annotations, labelled)
    return Verification(
        final_error, threshold_px, flagged, final_reproj, pair, disagrees, status, views
    )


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


def _score_flagged(annotations, rig, labelled, flagged, error, reprojected):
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
        e, r = _loo(annotations, rig, clean | batch)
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
                      "pair_error_px", "pair_disagrees", "views", "status"])  # fmt: skip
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
                              int(verification.views[i, j]), verification.status[i, j]])  # fmt: skip
                rows += 1
    return rows


def corrections_template(annotations: Annotations, verification: Verification) -> dict:
    """The corrections file written beside the report: one entry per flagged annotation,
    ``action`` "drop" (the default: left out), which the annotator may change to "keep"
    (use it as labelled) or "move" with ``xy`` (full-frame pixels of the right place);
    and one per annotation of a two-view pair that disagrees, ``action`` "keep" (the
    geometry cannot tell which of the two is wrong: look, then drop or move one)."""
    entries = []
    for i, j in zip(*np.nonzero(verification.flagged | verification.pair_disagrees), strict=True):
        flagged = bool(verification.flagged[i, j])
        score = verification.error_px[i, j] if flagged else verification.pair_error_px[i, j]
        entries.append({
            "frame": int(annotations.frames[i]), "camera": annotations.cameras[i],
            "landmark": MACAQUE.landmarks[j], "action": "drop" if flagged else "keep",
            "reason": "leave-one-out" if flagged else "two views disagree",
            "xy": [float(v) for v in annotations.points[i, j]],
            "error_px": round(float(score), 2),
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
    return Annotations(annotations.frames.copy(), annotations.cameras, points)


def load_corrections(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such corrections file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
