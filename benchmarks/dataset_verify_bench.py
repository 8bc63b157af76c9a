"""The verification figures of issue 17 (run through ``benchmarks/dataset_bench.py --figure
verify``): simulated annotators (σ noise on every visible landmark, 20-40 px errors in a
share of the annotations), verification at several thresholds and with its additions left
out in turn, follow-up rounds answered by the same annotators, the misses by cause, and the
default on the real Pose2Sim 4-camera calibration. See dataset_bench.py's docstring.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from acquisition.studio import scene_ground_truth, simulate_scene
from inference.dataset.annotations import Annotations, merge_annotations
from inference.dataset.followup import DEFAULT_SPARE, propose_followup
from inference.dataset.proposals import propose_views, proposed_view_truth
from inference.dataset.verification import DEFAULT_THRESHOLD_MRAD, REASONS, verify_annotations
from inference.geometry import studio_rig
from inference.geometry.skeleton import MACAQUE

SEED = 17
REAL_CALIBRATION = (
    Path(__file__).resolve().parents[1] / "tests/data/reference/pose2sim_demo_calib_scene.toml"
)


def _corrupt(clean, rng, *, sigma_px, error_share):
    """Annotation noise on every labelled point and 20-40 px errors in ``error_share`` of them."""
    noisy = clean + rng.normal(0.0, sigma_px, clean.shape)
    labelled = np.isfinite(clean[..., 0])
    injected = labelled & (rng.random(labelled.shape) < error_share)
    angle = rng.uniform(0, 2 * np.pi, labelled.shape)
    size = rng.uniform(20.0, 40.0, labelled.shape)
    offset = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * size[..., None]
    noisy[injected] += offset[injected]
    return noisy, labelled, injected


def annotate(scene, rig, keys, rng, *, sigma_px, error_share, n_views=4):
    """Simulated annotators: the visible landmarks of 4 proposed views, with noise and errors."""
    gt2d, visible = scene_ground_truth(scene, rig)
    frames, cams, clean = proposed_view_truth(
        scene.points3d[:, 0], gt2d[:, :, 0], visible[:, :, 0], rig, keys, n_views
    )
    noisy, labelled, injected = _corrupt(
        clean, rng, sigma_px=sigma_px, error_share=error_share
    )
    return Annotations(np.array(frames), tuple(cams), noisy), labelled, injected, gt2d, visible


def answer_followup(requests, rig, gt2d, visible, rng, *, sigma_px, error_share):
    """The simulated annotators of a follow-up task: the asked-for landmarks they can see
    inside the crop, with the first round's noise and errors."""
    frames, cams, clean = [], [], []
    for r in requests:
        v = rig.index_of(r.camera)
        truth = gt2d[r.frame, v, 0]
        in_crop = np.all((r.crop.to_crop(truth, r.crop.side) >= -0.5)
                         & (r.crop.to_crop(truth, r.crop.side) < r.crop.side - 0.5), axis=-1)  # fmt: skip
        asked = np.isin(MACAQUE.landmarks, r.landmarks)
        ok = asked & visible[r.frame, v, 0] & in_crop
        frames.append(r.frame)
        cams.append(r.camera)
        clean.append(np.where(ok[:, None], truth, np.nan))
    clean = np.array(clean).reshape(-1, MACAQUE.n_landmarks, 2)
    noisy, labelled, injected = _corrupt(clean, rng, sigma_px=sigma_px, error_share=error_share)
    asked = np.array([np.isin(MACAQUE.landmarks, r.landmarks) for r in requests], dtype=bool)
    # as the import records it from the task: each crop asked for its landmarks only
    asked = asked.reshape(-1, MACAQUE.n_landmarks)
    return Annotations(np.array(frames, dtype=int), tuple(cams), noisy, asked), labelled, injected


def _rates(ver, labelled, injected) -> dict:
    """Flag rates over all annotations (unverifiable ones count as not flagged), over the
    tested ones (leave-one-out), and the flags by reason."""
    clean = labelled & ~injected
    tested = (ver.status == "verified") | ver.outvoted

    def share(mask, where):
        return float(mask[where].mean()) if where.any() else None

    return {
        "annotations": int(labelled.sum()), "injected": int(injected.sum()),
        "injected_flagged_of_all": share(ver.flagged, injected),
        "clean_flagged_of_all": share(ver.flagged, clean),
        "unverifiable_share": share(ver.unverifiable, labelled),
        "injected_unverifiable": share(ver.unverifiable, injected),
        "injected_flagged_of_tested": share(ver.outvoted, injected & tested),
        "clean_flagged_of_tested": share(ver.outvoted, clean & tested),
        "flags_by_reason": {r: {"injected": int((ver.reason[injected] == r).sum()),
                                "clean": int((ver.reason[clean] == r).sum())} for r in REASONS},
    }  # fmt: skip


def _by_views(ver, labelled, injected) -> dict:
    """The rates by the number of views annotating the (frame, landmark): 1, 2, 3, 4, 5+."""
    out = {}
    for n in (1, 2, 3, 4, 5):
        here = labelled & ((ver.views >= 5) if n == 5 else (ver.views == n))
        if here.any():
            r = _rates(ver, labelled & here, injected & here)
            out["5+" if n == 5 else str(n)] = {k: r[k] for k in (
                "annotations", "injected", "injected_flagged_of_all", "clean_flagged_of_all",
                "unverifiable_share")}  # fmt: skip
    return out


# Verification variants measured beside the default at its threshold: each addition of
# the skeleton and pair flags left out in turn, and the leave-one-out alone (the baseline).
VARIANTS = {
    "default": {},
    "no pair flags": {"flag_pairs": False},
    "no skeleton prior": {"skeleton": None},
    "skeleton prior on 1-2 views only": {"bones_in_loo": False},
    "baseline: leave-one-out only": {"flag_pairs": False, "skeleton": None},
}
BASELINE = "baseline: leave-one-out only"


def _misses(ver, annotations, injected) -> dict:
    """The injected errors left unflagged, by cause: unverifiable (by views, and why), or
    passed its test (one error in the landmark, or two or more)."""
    _, row = np.unique(annotations.frames, return_inverse=True)
    errors = np.zeros((row.max() + 1, MACAQUE.n_landmarks), dtype=int)
    np.add.at(errors, row, injected.astype(int))
    errors = errors[row]
    out: dict[str, int] = {}
    for i, j in zip(*np.nonzero(injected & ~ver.flagged), strict=True):
        v = int(ver.views[i, j])
        if ver.status[i, j] == "unverifiable":
            cause = ("unverifiable: 1 view" if v == 1 else "unverifiable: 2 views" if v == 2
                     else "unverifiable: 2 left after flags")  # fmt: skip
        else:
            cause = "passed: 2+ errors in the landmark" if errors[i, j] >= 2 else "passed: 1 error"
            cause += f", {min(v, 5)}{'+' if v >= 5 else ''} views"
        out[cause] = out.get(cause, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def figure_verify(
    n_frames: int,
    thresholds: list[float],
    followup_thresholds: list[float],
    followup_rounds: int = 3,
    spare: int = DEFAULT_SPARE,
) -> dict:
    scene = simulate_scene(n_frames, seed=SEED)
    rig = studio_rig(62)
    keys = np.arange(0, n_frames, 3)
    out = {
        "keyframes": len(keys),
        "sigma_px": 2.5,
        "error_share": 0.1,
        "views_per_keyframe": 4,
        "first_round": [],
        "first_round_variants": {},
        "with_followup": [],
    }
    rng = np.random.default_rng(SEED)
    ann, labelled, injected, gt2d, visible = annotate(
        scene, rig, keys, rng, sigma_px=2.5, error_share=0.1
    )
    for threshold in thresholds:
        t0 = time.perf_counter()
        ver = verify_annotations(ann, rig, threshold_mrad=threshold)
        run = {"threshold_mrad": threshold, "threshold_px_at_f787": threshold * 0.787,
               **_rates(ver, labelled, injected), "seconds": round(time.perf_counter() - t0, 2)}  # fmt: skip
        if threshold == DEFAULT_THRESHOLD_MRAD:
            run["by_views"] = _by_views(ver, labelled, injected)
            run["bones"] = ver.bones.as_dict()
        out["first_round"].append(run)
    for name, options in VARIANTS.items():
        if name != "default":
            ver = verify_annotations(ann, rig, threshold_mrad=DEFAULT_THRESHOLD_MRAD, **options)
            out["first_round_variants"][name] = _rates(ver, labelled, injected)
    # how proposing more views would do instead: annotations by the views of their landmark
    out["views_per_keyframe_alternatives"] = {}
    for n_views in (3, 4, 5, 6):
        counts = []
        for f in keys:
            chosen = propose_views(scene.points3d[f, 0].mean(axis=0), rig, n_views=n_views)
            counts.append(visible[f, rig.indices_of(chosen), 0].sum(axis=0))
        counts = np.array(counts)
        out["views_per_keyframe_alternatives"][n_views] = {
            "annotations": int(counts.sum()),
            "share_in_1_or_2_views": float(counts[(counts == 1) | (counts == 2)].sum() / counts.sum()),
        }  # fmt: skip
    # follow-up rounds: ask, answer (same noise and errors), verify again; per threshold,
    # then the baseline as it was (leave-one-out only, follow-ups blind to what was asked)
    configs = [(t, "default") for t in followup_thresholds] + [(DEFAULT_THRESHOLD_MRAD, BASELINE)]
    for threshold, name in configs:
        out["with_followup"].append(
            _followup_rounds(ann, labelled, injected, gt2d, visible, rig, rng_seed=SEED + 1,
                             threshold=threshold, rounds=followup_rounds, spare=spare,
                             variant=name)
        )  # fmt: skip
    return out


def _followup_rounds(
    ann, labelled, injected, gt2d, visible, rig, *, rng_seed, threshold, rounds, spare, variant
):
    """``rounds`` follow-up rounds answered by the simulated annotators, figures after each;
    at the end the misses by cause and the other variants on the same annotations."""
    rng = np.random.default_rng(rng_seed)
    options = VARIANTS[variant]
    first_images, first_landmarks = len(ann.frames), int(labelled.sum())
    ver = verify_annotations(ann, rig, threshold_mrad=threshold, **options)
    runs = []
    for round_ in range(1, rounds + 1):
        t0 = time.perf_counter()
        # the baseline's follow-up did not know what each image asked for
        asked = np.ones_like(labelled) if variant == BASELINE else None
        requests = propose_followup(ann, ver, rig, spare=spare, asked=asked)
        more, more_labelled, more_injected = answer_followup(
            requests, rig, gt2d, visible, rng, sigma_px=2.5, error_share=0.1
        )
        asked = sum(len(r.landmarks) for r in requests)
        ann = merge_annotations([(ann, "round"), (more, f"follow-up {round_}")])
        labelled = np.concatenate([labelled, more_labelled])
        injected = np.concatenate([injected, more_injected])
        ver = verify_annotations(ann, rig, threshold_mrad=threshold, **options)
        runs.append({
            "threshold_mrad": threshold, "variant": variant, "followup_rounds": round_,
            "images_asked": len(requests),
            "landmarks_asked": asked, "landmarks_answered": int(more_labelled.sum()),
            "extra_images_share": len(ann.frames) / first_images - 1.0,
            "extra_landmark_annotations_share": int(labelled.sum()) / first_landmarks - 1.0,
            **_rates(ver, labelled, injected), "by_views": _by_views(ver, labelled, injected),
            "seconds": round(time.perf_counter() - t0, 2),
        })  # fmt: skip
    runs[-1]["misses"] = _misses(ver, ann, injected)
    if variant == "default":
        runs[-1]["variants_on_these_annotations"] = {
            name: _rates(verify_annotations(ann, rig, threshold_mrad=threshold, **o), labelled, injected)
            for name, o in VARIANTS.items() if name != "default"
        }  # fmt: skip
    return runs


def _axes_meeting_point(rig) -> np.ndarray:
    """The point nearest every camera's optical axis (least squares)."""
    a, b = np.zeros((3, 3)), np.zeros(3)
    for camera in rig:
        d = camera.rotation[2]
        m = np.eye(3) - np.outer(d, d)
        a += m
        b += m @ camera.center
    return np.linalg.solve(a, b)


def figure_verify_real(n_frames: int, threshold_mrad: float) -> dict:
    """The default threshold on the released 4-camera Pose2Sim calibration (f ~ 1675 px):
    simulated macaque poses moved to where the cameras look, every landmark in frame and
    not occluded (body model) annotated in all 4 views; noise and errors either fixed in
    pixels or scaled with the focal length (the animal's image is 2.1 x larger there)."""
    from inference.dataset.propagation import occluded
    from inference.geometry import Rig

    rig = Rig.load(REAL_CALIBRATION)
    scene = simulate_scene(n_frames, seed=SEED)
    keys = np.arange(0, n_frames, 3)
    poses = scene.points3d[keys, 0]
    poses = poses - poses.mean(axis=1, keepdims=True) + _axes_meeting_point(rig)
    poses[..., 2] += 0.3
    out = {"calibration": str(REAL_CALIBRATION.name), "focal_px": rig.focal_lengths.round(1).tolist(),
           "threshold_mrad": threshold_mrad, "threshold_px": (threshold_mrad * rig.focal_lengths / 1000).round(1).tolist(),
           "runs": []}  # fmt: skip
    for scaled in (False, True):
        rng = np.random.default_rng(SEED)
        frames, cams, points, labelled = [], [], [], []
        for k in range(len(keys)):
            for camera in rig:
                uv = camera.project(poses[k])
                w, h = camera.size
                seen = (
                    ~occluded(camera.center, poses[k])
                    & (uv[:, 0] >= 0)
                    & (uv[:, 0] < w)
                    & (uv[:, 1] >= 0)
                    & (uv[:, 1] < h)
                )
                scale = camera.focal / 787.0 if scaled else 1.0
                noisy = uv + rng.normal(0, 2.5 * scale, uv.shape)
                frames.append(k)
                cams.append(camera.name)
                points.append(np.where(seen[:, None], noisy, np.nan))
                labelled.append(seen)
        points, labelled = np.array(points), np.array(labelled)
        injected = labelled & (rng.random(labelled.shape) < 0.1)
        angle = rng.uniform(0, 2 * np.pi, labelled.shape)
        focal = rig.focal_lengths[rig.indices_of(cams)][:, None]
        size = rng.uniform(20, 40, labelled.shape) * (focal / 787.0 if scaled else 1.0)
        points[injected] += (np.stack([np.cos(angle), np.sin(angle)], -1) * size[..., None])[
            injected
        ]
        ann = Annotations(np.array(frames), tuple(cams), points)
        ver = verify_annotations(ann, rig, threshold_mrad=threshold_mrad)
        # every camera of this rig is annotated already: a follow-up round has none to ask
        followup_images = len(propose_followup(ann, ver, rig))
        baseline = verify_annotations(ann, rig, threshold_mrad=threshold_mrad, **VARIANTS[BASELINE])
        out["runs"].append({
            "noise_and_errors": "scaled by f/787" if scaled else "fixed px (sigma 2.5, 20-40 px)",
            **_rates(ver, labelled, injected), "by_views": _by_views(ver, labelled, injected),
            "bones": ver.bones.as_dict(), "followup_images_possible": followup_images,
            "baseline": _rates(baseline, labelled, injected),
        })  # fmt: skip
    return out
