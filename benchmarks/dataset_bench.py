"""Figures of the training-data pipeline (issue 17) on the simulated studio, fixed seed.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/dataset_bench.py [--figure keyframes|verify|propagate|train|all]

keyframes: at ratio R every action of the sequence is represented among the keyframes,
  and the Kolmogorov-Smirnov distance between the keyframes' and the sequence's 3D
  centre-speed distributions, against uniform sampling at the same count.
verify: annotation noise sigma 2.5 px, 20-40 px errors injected into 10 % of the
  annotations, 4 proposed views per keyframe: share of injected errors flagged, share of
  clean annotations flagged, over all annotations (an unverifiable one, < 3 views, counts
  as not flagged), over the tested ones, by the number of views of the landmark and by
  the reason of the flag; then after follow-up rounds (`propose_followup`, one spare
  view) answered by the same simulated annotators (same noise and errors), with the
  misses by cause; each with the verification's additions left out in turn (VARIANTS)
  and the issue's baseline (leave-one-out only, follow-ups blind to what was asked) run
  alongside; and on the real Pose2Sim calibration.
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

from acquisition.studio import ACTION_NAMES, StudioRenderer, simulate_scene
from acquisition.studio.render import scaled_rig
from benchmarks.dataset_verify_bench import SEED, annotate, figure_verify, figure_verify_real
from inference.dataset.keyframes import (
    centre_speed,
    centre_track,
    distribution_distance,
    keyframe_count,
    select_keyframes,
    uniform_keyframes,
)
from inference.dataset.propagation import amplification, propagate
from inference.dataset.verification import DEFAULT_THRESHOLD_MRAD
from inference.geometry import studio_rig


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
    parser.add_argument(
        "--train-runs", nargs="+", default=["annotated_only", "propagated"],
        choices=["annotated_only", "propagated", "propagated_truly_visible"],
        help="train figure: the training sets to train on (the oracle-visibility one is a diagnosis)",
    )
    parser.add_argument(
        "--train-every", type=int, default=10,
        help="train figure: a keyframe every N frames of the 300 (10: 30 keyframes, 120 annotated images)",
    )
    parser.add_argument(
        "--train-dir", type=Path,
        help="train figure: keep the training sets and models here (default: a temporary folder)",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    results: dict = {"seed": SEED}
    if args.figure in ("keyframes", "all"):
        results["keyframes"] = figure_keyframes(args.keyframe_frames, args.ratio)
    if args.figure in ("verify", "all"):
        results["verify"] = figure_verify(
            args.frames,
            [10.0, DEFAULT_THRESHOLD_MRAD, 15.0, 20.0],
            [DEFAULT_THRESHOLD_MRAD, 10.0],
        )
        results["verify_real_calibration"] = [
            figure_verify_real(args.frames, t) for t in (DEFAULT_THRESHOLD_MRAD, 10.0)
        ]
    if args.figure in ("propagate", "all"):
        results["propagate"] = figure_propagate(args.frames)
    if args.figure in ("train", "all") and args.train_steps > 0:
        from benchmarks.dataset_train_bench import figure_train

        runs = tuple(args.train_runs)
        if args.train_dir is not None:
            args.train_dir.mkdir(parents=True, exist_ok=True)
            results["train"] = figure_train(args.train_dir, args.train_steps, SEED, runs=runs, every=args.train_every)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                results["train"] = figure_train(Path(tmp), args.train_steps, SEED, runs=runs, every=args.train_every)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
