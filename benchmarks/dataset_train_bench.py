"""The training figure of issue 17: a propagated set against the annotated views alone.

Both sets come from the same simulated annotations (4 views per keyframe, sigma 2.5 px at
full resolution); the propagated one adds every other view of a 62-camera studio where
the verified 3D landmarks are in frame and not occluded. Each set (with the nine
augmentations) trains the demo pose machine for the same number of steps; held-out PCK
comes from ``inference.model.evaluate`` (other seeds, other animal sizes), on two sets of
cameras: the model issue's 8-camera studio, and every view of the 62-camera rig the
annotations were made on (the cameras a lab's model then runs on, far and oblique ones
included; a view counts where the animal is in it).

Run through ``benchmarks/dataset_bench.py --figure train --train-steps N``. The paper's
claim needs thousands of steps (hours on a few CPU cores); small N only exercises it.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np

from acquisition.studio import StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.dataset.annotations import Annotations
from inference.dataset.propagation import Labels, propagate
from inference.dataset.proposals import proposed_view_truth
from inference.dataset.training_export import write_label_training_set
from inference.dataset.verification import apply_corrections, verify_annotations
from inference.geometry import studio_rig

DOWNSCALE = 2


class _Frames:
    def __init__(self, scene, rig) -> None:
        self.scene, self.rig = scene, rig
        self.renderer = StudioRenderer(rig, noise_seed=3, cache_cameras=62)
        self.frame = functools.lru_cache(maxsize=None)(self._frame)

    def _frame(self, camera: str, index: int) -> np.ndarray:
        return self.renderer.render(self.scene, self.rig.index_of(camera), int(index))


def _annotated_only(labels: Labels) -> Labels:
    rows = labels.annotated.any(axis=1)
    return Labels(labels.frames[rows], tuple(np.array(labels.cameras)[rows]), labels.points[rows],
                  labels.annotated[rows], labels.annotated[rows], labels.points3d, labels.frame_ids)  # fmt: skip


def _held_out_pck(model, spec) -> tuple[float, float]:
    """(strict, swap-agnostic) PCK over visible landmarks of the model's held-out views.

    The 2D part of ``inference.model.evaluate`` (its 3D part is left out: 2D is the figure)."""
    from inference.model.evaluate import detect_held_out, pixel_errors

    rig = scaled_rig(studio_rig(spec.n_cameras), spec.downscale)
    d = detect_held_out(model, spec, rig)
    strict, agnostic = pixel_errors(d)
    limit = spec.pck_fraction * d.diagonal_px[..., None]
    scores = []
    for errors in (strict, agnostic):
        hit = (
            errors[np.isfinite(errors)] <= np.broadcast_to(limit, errors.shape)[np.isfinite(errors)]
        )
        scores.append(float(hit.mean()))
    return scores[0], scores[1]


RUNS = ("annotated_only", "propagated", "propagated_truly_visible")


def _truly_visible(labels: Labels, rig, visible: np.ndarray) -> Labels:
    """The propagated set with each label's visibility ANDed with the renderer's (an oracle:
    what the set would teach if the body model's occlusion test never erred)."""
    seen = visible[labels.frames, rig.indices_of(list(labels.cameras)), 0]
    return Labels(labels.frames, labels.cameras, labels.points, labels.visible & (seen | labels.annotated),
                  labels.annotated, labels.points3d, labels.frame_ids)  # fmt: skip


def figure_train(
    directory: Path, steps: int, seed: int, n_frames: int = 300, every: int = 10,
    runs: tuple[str, ...] = RUNS[:2], held_out_cameras: tuple[int, ...] = (8, 62),
) -> dict:
    from inference.model.evaluate import HeldOutSpec
    from inference.model.runtime import PoseModel
    from inference.model.train import TrainingRecipe, train

    scene = simulate_scene(n_frames, seed=seed)
    rig = scaled_rig(studio_rig(62), DOWNSCALE)
    rng = np.random.default_rng(seed)
    gt2d, visible = scene_ground_truth(scene, rig)
    frames, cams, clean = proposed_view_truth(
        scene.points3d[:, 0], gt2d[:, :, 0], visible[:, :, 0], rig, range(0, n_frames, every)
    )
    points = clean + rng.normal(0, 2.5 / DOWNSCALE, clean.shape)  # NaN where hidden stays NaN
    annotations = Annotations(np.array(frames), cams, points)
    flags = verify_annotations(annotations, rig).flagged
    kept = apply_corrections(annotations, flags, {"format": "oms-annotation-corrections"}, "none")
    labels = propagate(kept, rig)
    reader = _Frames(scene, rig)
    out: dict = {"train_steps": steps, "keyframe_every": every, "annotated_images": len(frames), "runs": {}}
    specs = {n: HeldOutSpec(n_sequences=2, frames_per_sequence=6, downscale=DOWNSCALE, n_cameras=n)
             for n in held_out_cameras}  # fmt: skip
    subsets = {"annotated_only": lambda: _annotated_only(labels), "propagated": lambda: labels,
               "propagated_truly_visible": lambda: _truly_visible(labels, rig, visible)}  # fmt: skip
    for name in runs:
        subset = subsets[name]()
        t0 = time.perf_counter()
        data = directory / name
        manifest = write_label_training_set(data, subset, reader, crop_size=128)
        recipe = TrainingRecipe(
            steps=steps, seed=seed, checkpoint_every=max(steps, 1), warmup_steps=min(100, steps)
        )
        train(data, directory / f"{name}.onnx", recipe, progress=False)
        trained = time.perf_counter() - t0
        model = PoseModel.load(directory / f"{name}.onnx")
        run: dict = {"crops": sum(s["count"] for s in manifest["shards"]), "train_seconds": round(trained, 1)}
        for n, spec in specs.items():
            strict, agnostic = _held_out_pck(model, spec)
            run[f"held_out_{n}_cameras"] = {"pck_strict": strict, "pck_swap_agnostic": agnostic}
        out["runs"][name] = run
    return out
