"""Held-out evaluation of a pose model on the simulated studio, in 2D and through the
triangulator in 3D.

Held-out sequences differ from the training data (:mod:`inference.model.studio_data`)
in seed (so motion), in animal size (masses outside the training range) and in look
(the studio's standard appearance, Mono8 cameras with their default noise, full
resolution); they are seen by the 8 cameras of ``studio_rig(8)``. Each view's crop is
the model's box around the animal's projected landmarks (where the live system would
reproject its last 3D pose).

2D: PCK at ``pck_fraction`` of the animal's bounding-box diagonal (landmark bounding
box, full-frame pixels) per landmark over the views where the landmark is visible,
strict (a left/right confusion is an error) and swap-agnostic (per symmetric pair and
view, the better of the two label assignments). 3D: the detections of the 8 views are
triangulated (RANSAC, with and without the triangulator's per-view left/right swap
resolution) and compared with the true positions.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio import StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.geometry.triangulation import DEFAULT_THRESHOLD_MRAD, triangulate
from inference.model.runtime import PoseModel

BODY_AXIS = ("nose", "head", "neck", "hip", "tail")
LIMBS = tuple(n for n in MACAQUE.landmarks if n not in BODY_AXIS)
GOAL_PCK_BODY_AXIS = 0.9
GOAL_PCK_LIMBS_STRICT = 0.75
GOAL_MEDIAN_3D_M = 0.02


@dataclass(frozen=True)
class HeldOutSpec:
    """The held-out sequences: seeds, sizes and cameras disjoint from the training data."""

    n_sequences: int = 4
    frames_per_sequence: int = 15
    frame_step: int = 10  # every 10th frame at 30 Hz: a third of a second apart
    n_cameras: int = 8
    masses_kg: tuple[float, ...] = (5.5, 12.0)  # training draws 6-11 kg
    seed: int = 1_000_003
    pixel_format: str = PixelFormat.MONO8.value
    pck_fraction: float = 0.1
    min_confidence: float = 0.1  # detections below it are not triangulated
    threshold_mrad: float = DEFAULT_THRESHOLD_MRAD  # RANSAC inlier angle: the same at any downscale
    downscale: int = 1  # render the cameras this many times smaller (quick looks only)

    def __post_init__(self) -> None:
        for name in ("n_sequences", "frames_per_sequence", "frame_step"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.downscale not in (1, 2, 4, 8):
            raise ValueError(f"downscale must be 1, 2, 4 or 8, got {self.downscale!r}")
        if self.n_cameras < 2:
            raise ValueError(f"n_cameras must be >= 2 to triangulate, got {self.n_cameras!r}")


@dataclass(frozen=True)
class Detections:
    """Per frame, view and landmark: predicted and true pixels, visibility, crop flags."""

    points2d: np.ndarray  # (F, V, J, 2) predicted, NaN where no crop was taken
    confidence: np.ndarray  # (F, V, J), 0 where no crop
    truth2d: np.ndarray  # (F, V, J, 2)
    visible: np.ndarray  # (F, V, J) bool
    diagonal_px: np.ndarray  # (F, V) bounding-box diagonal, NaN where no crop
    truth3d: np.ndarray  # (F, J, 3)


def detect_held_out(
    model: PoseModel, spec: HeldOutSpec, rig: Rig, progress: bool = False
) -> Detections:
    """Render the held-out sequences and run ``model`` on every view that sees the animal."""
    pixel_format = PixelFormat(spec.pixel_format)
    renderer = StudioRenderer(rig, pixel_format=pixel_format, noise_seed=spec.seed)
    parts = []
    total = spec.n_sequences * spec.frames_per_sequence * len(rig)
    bar = tqdm(total=total, desc="evaluate", unit="view", disable=not progress)
    with bar:
        for i in range(spec.n_sequences):
            mass = spec.masses_kg[i % len(spec.masses_kg)]
            scene = simulate_scene(
                spec.frames_per_sequence * spec.frame_step, seed=spec.seed + i, masses_kg=(mass,)
            )
            frames = np.arange(0, scene.n_frames, spec.frame_step)
            scene = dataclasses.replace(
                scene, points3d=scene.points3d[frames], actions=scene.actions[frames]
            )
            truth2d, visible = scene_ground_truth(scene, rig)
            truth2d, visible = truth2d[:, :, 0], visible[:, :, 0]
            f_n, v_n, j_n = visible.shape
            points = np.full((f_n, v_n, j_n, 2), np.nan)
            confidence = np.zeros((f_n, v_n, j_n))
            diagonal = np.full((f_n, v_n), np.nan)
            for f in range(f_n):
                for v in range(v_n):
                    bar.update(1)
                    gt = truth2d[f, v]
                    finite = gt[np.all(np.isfinite(gt), axis=-1)]
                    if not visible[f, v].any() or len(finite) < 2:
                        continue
                    box = model.box_around(finite)
                    prediction = model.predict(renderer.render(scene, v, f), pixel_format, [box])
                    points[f, v] = prediction.points[0]
                    confidence[f, v] = prediction.confidence[0]
                    diagonal[f, v] = np.hypot(*(finite.max(axis=0) - finite.min(axis=0)))
            parts.append(
                Detections(points, confidence, truth2d, visible, diagonal, scene.points3d[:, 0])
            )
    return Detections(
        *(
            np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(Detections)
        )
    )


def pixel_errors(d: Detections) -> tuple[np.ndarray, np.ndarray]:
    """(strict, swap-agnostic) errors (F, V, J) in pixels; NaN where not visible or no crop."""
    strict = np.linalg.norm(d.points2d - d.truth2d, axis=-1)
    strict = np.where(d.visible, strict, np.nan)
    agnostic = strict.copy()
    for right, left in MACAQUE.symmetric_pairs:
        crossed_r = np.linalg.norm(d.points2d[..., left, :] - d.truth2d[..., right, :], axis=-1)
        crossed_l = np.linalg.norm(d.points2d[..., right, :] - d.truth2d[..., left, :], axis=-1)
        crossed_r = np.where(d.visible[..., right], crossed_r, np.nan)
        crossed_l = np.where(d.visible[..., left], crossed_l, np.nan)
        straight = np.nansum(np.stack([strict[..., right], strict[..., left]]), axis=0)
        crossed = np.nansum(np.stack([crossed_r, crossed_l]), axis=0)
        swap = crossed < straight
        agnostic[..., right] = np.where(swap, crossed_r, strict[..., right])
        agnostic[..., left] = np.where(swap, crossed_l, strict[..., left])
    return strict, agnostic


def triangulate_detections(d: Detections, rig: Rig, spec: HeldOutSpec, resolve_swaps: bool):
    """The one place this module calls the triangulator: (F, J, 3) points and the result."""
    confident = d.confidence >= spec.min_confidence
    points2d = np.where(confident[..., None], d.points2d, np.nan)
    confidence = np.where(confident, d.confidence, 0.0)
    result = triangulate(
        points2d,
        rig,
        confidence,
        threshold_mrad=spec.threshold_mrad,
        skeleton=MACAQUE if resolve_swaps else None,
    )
    return result.points3d, result


def _per_landmark(values: np.ndarray, reduce) -> dict[str, float | None]:
    out = {}
    for j, name in enumerate(MACAQUE.landmarks):
        column = values[..., j]
        column = column[np.isfinite(column)]
        out[name] = round(float(reduce(column)), 4) if column.size else None
    return out


def evaluate_model(
    model: PoseModel, spec: HeldOutSpec | None = None, progress: bool = False
) -> dict:
    """The evaluation report (JSON-ready); see the module docstring for what it measures."""
    spec = spec or HeldOutSpec()
    rig = scaled_rig(studio_rig(spec.n_cameras), spec.downscale)
    d = detect_held_out(model, spec, rig, progress)
    strict, agnostic = pixel_errors(d)
    limit = spec.pck_fraction * d.diagonal_px[..., None]

    def pck(errors):
        hit = np.where(np.isfinite(errors), errors <= limit, np.nan)
        return _per_landmark(hit, np.mean)

    report: dict = {
        "model": str(model.path) if model.path else None,
        "model_name": model.contract.metadata.get("model_name"),
        "input_size": model.input_size,
        "held_out": dataclasses.asdict(spec),
        "views_evaluated": int(np.isfinite(d.diagonal_px).sum()),
        "visible_landmarks": {
            n: int(d.visible[..., j][np.isfinite(d.diagonal_px)].sum())
            for j, n in enumerate(MACAQUE.landmarks)
        },
        "pck_threshold": f"{spec.pck_fraction} x landmark bounding-box diagonal (full-frame px)",
        "pck_strict": pck(strict),
        "pck_swap_agnostic": pck(agnostic),
        "median_error_px_strict": _per_landmark(strict, np.median),
    }
    names = MACAQUE.landmarks
    for key, scores in (
        ("strict", report["pck_strict"]),
        ("swap_agnostic", report["pck_swap_agnostic"]),
    ):
        report[f"pck_{key}_body_axis_min"] = min(
            scores[n] for n in BODY_AXIS if scores[n] is not None
        )
        report[f"pck_{key}_limbs_min"] = min(scores[n] for n in LIMBS if scores[n] is not None)
    for resolve in (True, False):
        points3d, result = triangulate_detections(d, rig, spec, resolve)
        error = np.linalg.norm(points3d - d.truth3d, axis=-1)
        finite = error[np.isfinite(error)]
        block = {
            "median_error_m": round(float(np.median(finite)), 4) if finite.size else None,
            "per_landmark_median_error_m": _per_landmark(error, np.median),
            "reconstructed_fraction": round(float(np.isfinite(error).mean()), 4),
            "views_relabelled_fraction": round(float(result.swapped.any(axis=-1).mean()), 4),
        }
        if resolve:
            report.update(block)
        else:
            report["without_swap_resolution"] = block
    per = report["per_landmark_median_error_m"]
    report["goals"] = {
        "pck_body_axis_ge_0.9": all(
            (report["pck_strict"][n] or 0) >= GOAL_PCK_BODY_AXIS for n in BODY_AXIS
        ),
        "pck_limbs_strict_ge_0.75": all(
            (report["pck_strict"][n] or 0) >= GOAL_PCK_LIMBS_STRICT for n in LIMBS
        ),
        "median_3d_le_0.02_m": report["median_error_m"] is not None
        and report["median_error_m"] <= GOAL_MEDIAN_3D_M,
        "per_landmark_3d_le_0.02_m": all(
            per[n] is not None and per[n] <= GOAL_MEDIAN_3D_M for n in names
        ),
    }
    return report
