"""Figures of the training-data pipeline (issue 17) on the simulated studio, fixed seed.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/dataset_bench.py [--figure keyframes|verify|propagate|train|all]

keyframes: at ratio R every action of the sequence is represented among the keyframes,
  and the Kolmogorov-Smirnov distance between the keyframes' and the sequence's 3D
  centre-speed distributions, against uniform sampling at the same count.
verify: annotation noise sigma 2.5 px, 20-40 px errors injected into 10 % of the
  annotations, 4 proposed views per keyframe: share of injected errors flagged, share of
  clean annotations flagged (over the annotations that can be tested: >= 3 views).
propagate: propagated labels' error against ground truth (median, p95 px) and the
  amplification with 4 annotated views of rigs of 8, 16 and 62 cameras.
train: --train-steps N trains the demo pose machine on a propagated set and on the
  annotated views alone (same annotations) and reports held-out PCK of both.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from acquisition.studio import ACTION_NAMES, StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.dataset.annotations import Annotations
from inference.dataset.keyframes import (
    centre_speed,
    centre_track,
    distribution_distance,
    keyframe_count,
    select_keyframes,
    uniform_keyframes,
)
from inference.dataset.propagation import amplification, propagate
from inference.dataset.proposals import propose_views
from inference.dataset.verification import DEFAULT_THRESHOLD_MRAD, verify_annotations
from inference.geometry import studio_rig

SEED = 17
REAL_CALIBRATION = (
    Path(__file__).resolve().parents[1] / "tests/data/reference/pose2sim_demo_calib_scene.toml"
)


def figure_keyframes(n_frames: int, ratio: float) -> dict:
    scene = simulate_scene(n_frames, seed=SEED)
    rig = scaled_rig(studio_rig(8), 4)
    renderer = StudioRenderer(rig, noise_seed=SEED)
    t0 = time.perf_counter()
    views = [
        np.stack([renderer.render(scene, v, f) for f in range(n_frames)]) for v in range(len(rig))
    ]
    backgrounds = [renderer.view(v).background[None] for v in range(len(rig))]
    render_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    track = centre_track(views, rig, backgrounds)
    track_s = time.perf_counter() - t0
    speed = centre_speed(track.centres, scene.fps)
    true_speed = centre_speed(scene.points3d.mean(axis=2), scene.fps)
    n = keyframe_count(n_frames, ratio=ratio)
    keys = select_keyframes(speed, count=n)
    uniform = uniform_keyframes(n_frames, n)
    actions = scene.actions[:, 0]
    present = sorted({ACTION_NAMES[a] for a in actions})
    covered = sorted({ACTION_NAMES[a] for a in actions[keys]})
    err = np.linalg.norm(track.centres[:, 0] - scene.points3d[:, 0].mean(axis=1), axis=-1)
    return {
        "frames": n_frames, "ratio": ratio, "keyframes": int(n),
        "actions_in_sequence": present, "actions_in_keyframes": covered,
        "every_action_represented": present == covered,
        "actions_in_uniform": sorted({ACTION_NAMES[a] for a in actions[uniform]}),
        "ks_speed_keyframes": distribution_distance(true_speed[keys], true_speed),
        "ks_speed_uniform": distribution_distance(true_speed[uniform], true_speed),
        "mean_speed_m_s": {"sequence": float(true_speed.mean()), "keyframes": float(true_speed[keys].mean()),
                           "uniform": float(true_speed[uniform].mean())},
        "centre_error_m_median": float(np.nanmedian(err)), "centre_found_share": float(np.isfinite(err).mean()),
        "render_s": round(render_s, 1), "track_s": round(track_s, 1),
    }  # fmt: skip


def annotate(scene, rig, keys, rng, *, sigma_px, error_share, n_views=4):
    """Simulated annotators: the visible landmarks of 4 proposed views, with noise and errors."""
    gt2d, visible = scene_ground_truth(scene, rig)
    frames, cams, clean = [], [], []
    for f in keys:
        for name in propose_views(scene.points3d[f, 0].mean(axis=0), rig, n_views=n_views):
            v = rig.index_of(name)
            frames.append(int(f))
            cams.append(name)
            clean.append(np.where(visible[f, v, 0][:, None], gt2d[f, v, 0], np.nan))
    clean = np.array(clean)
    noisy = clean + rng.normal(0.0, sigma_px, clean.shape)
    labelled = np.isfinite(clean[..., 0])
    injected = labelled & (rng.random(labelled.shape) < error_share)
    angle = rng.uniform(0, 2 * np.pi, labelled.shape)
    size = rng.uniform(20.0, 40.0, labelled.shape)
    offset = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * size[..., None]
    noisy[injected] += offset[injected]
    return Annotations(np.array(frames), tuple(cams), noisy), labelled, injected, gt2d, visible


def figure_verify(n_frames: int, thresholds: list[float]) -> dict:
    scene = simulate_scene(n_frames, seed=SEED)
    rig = studio_rig(62)
    keys = np.arange(0, n_frames, 3)
    out = {
        "keyframes": len(keys),
        "sigma_px": 2.5,
        "error_share": 0.1,
        "views_per_keyframe": 4,
        "runs": [],
    }
    rng = np.random.default_rng(SEED)
    ann, labelled, injected, _, _ = annotate(scene, rig, keys, rng, sigma_px=2.5, error_share=0.1)
    for threshold in thresholds:
        t0 = time.perf_counter()
        ver = verify_annotations(ann, rig, threshold_mrad=threshold)
        tested = np.isfinite(ver.error_px) | ver.flagged
        out["runs"].append({
            "threshold_mrad": threshold, "threshold_px_at_f787": threshold * 0.787,
            "injected_flagged_of_tested": float(ver.flagged[injected & tested].mean()),
            "clean_flagged_of_tested": float(ver.flagged[labelled & ~injected & tested].mean()),
            "injected_flagged_of_all": float(ver.flagged[injected].mean()),
            "clean_flagged_of_all": float(ver.flagged[labelled & ~injected].mean()),
            "untestable_share": float((~tested[labelled]).mean()),
            "untestable_injected_in_disagreeing_pair": float(ver.pair_disagrees[injected & ~tested].mean()),
            "untestable_clean_in_disagreeing_pair": float(ver.pair_disagrees[labelled & ~injected & ~tested].mean()),
            "annotations": int(labelled.sum()), "injected": int(injected.sum()),
            "seconds": round(time.perf_counter() - t0, 2),
        })  # fmt: skip
    return out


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
        ver = verify_annotations(
            Annotations(np.array(frames), tuple(cams), points), rig, threshold_mrad=threshold_mrad
        )
        tested = np.isfinite(ver.error_px) | ver.flagged
        out["runs"].append({
            "noise_and_errors": "scaled by f/787" if scaled else "fixed px (sigma 2.5, 20-40 px)",
            "injected_flagged_of_tested": float(ver.flagged[injected & tested].mean()),
            "clean_flagged_of_tested": float(ver.flagged[labelled & ~injected & tested].mean()),
            "untestable_share": float((~tested[labelled]).mean()),
        })  # fmt: skip
    return out


def figure_propagate(n_frames: int) -> dict:
    scene = simulate_scene(n_frames, seed=SEED)
    keys = np.arange(0, n_frames, 3)
    out = {"keyframes": len(keys), "sigma_px": 2.5, "annotated_views": 4, "rigs": []}
    for n_cameras in (8, 16, 62):
        rig = studio_rig(n_cameras)
        rng = np.random.default_rng(SEED)
        ann, _, _, gt2d, visible = annotate(scene, rig, keys, rng, sigma_px=2.5, error_share=0.0)
        labels = propagate(ann, rig)
        v = rig.indices_of(list(labels.cameras))
        truth = gt2d[labels.frames, v, 0]
        true_vis = visible[labels.frames, v, 0]
        propagated = labels.visible & ~labels.annotated
        err = np.linalg.norm(labels.points - truth, axis=-1)[propagated]
        out["rigs"].append({
            "cameras": n_cameras, **amplification(labels),
            "propagated_error_px_median": float(np.nanmedian(err)),
            "propagated_error_px_p95": float(np.nanpercentile(err, 95)),
            "propagated_truly_visible_share": float(true_vis[propagated].mean()),
            "visible_recall": float((labels.visible & true_vis).sum() / max(true_vis.sum(), 1)),
        })  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--figure", default="all", choices=["keyframes", "verify", "propagate", "train", "all"]
    )
    parser.add_argument("--frames", type=int, default=900, help="sequence length (30 fps)")
    parser.add_argument(
        "--keyframe-frames", type=int, default=600, help="sequence length for keyframes (rendered)"
    )
    parser.add_argument("--ratio", type=float, default=0.05)
    parser.add_argument(
        "--train-steps", type=int, default=0, help="train figure: optimiser steps per run (0: skip)"
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    results: dict = {"seed": SEED}
    if args.figure in ("keyframes", "all"):
        results["keyframes"] = figure_keyframes(args.keyframe_frames, args.ratio)
    if args.figure in ("verify", "all"):
        results["verify"] = figure_verify(args.frames, [10.0, DEFAULT_THRESHOLD_MRAD, 15.0, 20.0])
        results["verify_real_calibration"] = figure_verify_real(args.frames, DEFAULT_THRESHOLD_MRAD)
    if args.figure in ("propagate", "all"):
        results["propagate"] = figure_propagate(args.frames)
    if args.figure in ("train", "all") and args.train_steps > 0:
        from benchmarks.dataset_train_bench import figure_train

        with tempfile.TemporaryDirectory() as tmp:
            results["train"] = figure_train(Path(tmp), args.train_steps, SEED)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
