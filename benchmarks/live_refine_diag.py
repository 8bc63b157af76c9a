"""The live path's refiner on real CNN detections: refined vs unrefined error per landmark.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/live_refine_diag.py [--frames 50] [--cameras 8] [--seed 0]
        [--late-trials 8 [--late-share 0.3]]

No processes: the demo's scene (``simulate_scene``, fixed seed) rendered through the demo's
rig (``studio_rig(V)`` scaled to 640 x 512), each index through the pose worker's own path
(``PoseWorker.process``: live tap -> crops from the foreground masks -> the shipped demo
model ``inference/model/demo/demo-pose-128.onnx`` -> peaks), then exactly what
``pose_server`` does: ``views_to_arrays``, robust RANSAC triangulation with the MACAQUE
left/right resolution, and a ``CausalRefiner`` (lag 0, window 15) fed the result. Prints
the median 3D error per landmark against the scene's ground truth, with and without the
refiner, and the share of frames where RANSAC found no inlier consensus per landmark.
Two closed loops (the worker crops around the pose it was last sent, as in the demo):
one publishing the triangulation (``--no-refine``), one publishing the refiner's output.

Findings (seed 0, 50 frames, 8 cameras, 2 workers as in the demo): unrefined 26.8 mm,
refined 34.5 mm before the fix, right hand 25.5 vs 179.1 mm (the demo's figures). The
first triangulated frame (the animal just found, low confidence, hip/legs 0.4-0.6 m off
from two-view fits) taught the refiner its limb lengths; held to 1 mm, quadratic against
a robust reprojection, they dragged the next frames' whole skeleton 0.2-0.4 m away from
good triangulations, and the workers, cropping around the published pose, then detected
worse. Fix (inference/geometry/causal_refine.py): lengths learned only from landmarks
with >= 3 RANSAC views and used only after 5 frames: refined 30.5 mm, right hand 30.3 mm.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from acquisition.livetap import LiveTapReader, LiveTapWriter  # noqa: E402
from acquisition.studio import RenderedFrameSource, simulate_scene  # noqa: E402
from acquisition.studio.render import scaled_rig  # noqa: E402
from acquisition.studio.sim_rig import camera_blocks  # noqa: E402
from inference.geometry import MACAQUE, CausalRefiner, triangulate  # noqa: E402
from inference.geometry.studio_rig import studio_rig  # noqa: E402
from inference.live.detections_wire import views_to_arrays  # noqa: E402
from inference.workers import PoseWorker, WorkerConfig  # noqa: E402
from inference.workers.crop_plan import estimate_from_pose  # noqa: E402

HOSTS = 2  # as oms demo
MODEL = REPO / "inference" / "model" / "demo" / "demo-pose-128.onnx"


def render(n_frames: int, n_cameras: int, seed: int):
    """(rig, (F, V, H, W) Mono8 frames, (F, J, 3) truth) of the demo's scene and rig."""
    rig = scaled_rig(studio_rig(n_cameras), 2)
    scene = simulate_scene(n_frames, seed=seed)
    source = RenderedFrameSource(scene, rig)
    frames = np.stack([np.stack([source.frame(c, k) for c in range(len(rig))]) for k in range(n_frames)])
    return rig, frames, scene.points3d[:, 0]


def closed_loop(rig, frames, refine: bool, late_share: float = 0.0, rng=None):
    """Per frame: (F, J, 3) published poses, (F, J, 3) triangulated, (F, J) no RANSAC consensus.

    As in the demo, the worker crops around the last published pose (tracking), so the
    refiner's output feeds back into the next index's detections. Each pose reaches each
    worker before the next index, or, with probability ``late_share`` (drawn from ``rng``),
    one index later: the processes' timing in the demo."""
    refiner = CausalRefiner(rig, lag_frames=0, window_frames=15, skeleton=MACAQUE) if refine else None
    published, raw, no_consensus = [], [], []
    height, width = frames.shape[2:]
    with tempfile.TemporaryDirectory() as tmp:
        # The demo's two hosts: one worker per half of the cameras, each with its own masks.
        workers = [
            PoseWorker(WorkerConfig(host=f"h{h}", cameras=tuple(rig[c] for c in block), model_path=MODEL,
                                    detections_endpoint=f"ipc://{tmp}/det", tap_prefix="diag", tap_directory=tmp))
            for h, block in enumerate(camera_blocks(len(rig), HOSTS))
        ]  # fmt: skip
        writers = [LiveTapWriter("diag", c.name, slot_bytes=width * height, directory=tmp) for c in rig]
        readers = [LiveTapReader("diag", [c.name for c in w.config.cameras], directory=tmp) for w in workers]
        pending: list[list[tuple[int, object]]] = [[] for _ in workers]  # (due index, estimate)
        try:
            for k in range(frames.shape[0]):
                for writer, image in zip(writers, frames[k], strict=True):
                    writer.publish(k, image, pixel_format="Mono8", width=width, height=height, stride=width,
                                   host_receive_ns=0)  # fmt: skip
                views = []
                for w, (worker, reader) in enumerate(zip(workers, readers, strict=True)):
                    due = [e for t, e in pending[w] if t <= k]
                    if due:  # the workers' pose subscription
                        worker._estimate = due[-1]
                    pending[w] = [(t, e) for t, e in pending[w] if t > k]
                    views += list(worker.process(k, reader.gather(k, timeout_s=1.0)).views)
                points, confidence = views_to_arrays(views, rig.names)
                result = triangulate(points, rig, confidence, skeleton=MACAQUE, mode="robust")
                pose = result.points3d if refiner is None else refiner.push(points, result, confidence)
                estimate = estimate_from_pose(pose, k)
                if estimate is not None:
                    for queue in pending:
                        late = late_share > 0 and rng.random() < late_share
                        queue.append((k + 1 + int(late), estimate))
                published.append(pose)
                raw.append(result.points3d)
                no_consensus.append(~result.inliers.any(axis=0))
        finally:
            for closable in [*readers, *writers, *workers]:
                closable.close()
    return np.stack(published), np.stack(raw), np.stack(no_consensus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--late-trials", type=int, default=0,
        help="instead: N refined closed loops, each pose reaching a worker one index late "
             "with probability --late-share (the start-up acquisition check of docs/demo.md)",
    )  # fmt: skip
    parser.add_argument("--late-share", type=float, default=0.3)
    args = parser.parse_args()
    if args.late_trials:
        rig, frames, truth = render(args.frames, args.cameras, args.seed)
        hip = MACAQUE.landmarks.index("hip")
        print(f"scene seed {args.seed}, {args.cameras} cameras, late share {args.late_share}")
        print(f"{'trial':>5s} {'median mm':>9s} {'hip mm':>7s}  first poses' hip, mm")
        for trial in range(args.late_trials):
            pose, _, _ = closed_loop(rig, frames, refine=True, late_share=args.late_share,
                                     rng=np.random.default_rng(trial))  # fmt: skip
            error = np.linalg.norm(pose - truth, axis=-1) * 1e3
            first = " ".join("-" if not np.isfinite(e) else f"{e:.0f}" for e in error[:6, hip])
            print(f"{trial:5d} {np.nanmedian(error):9.1f} {np.nanmedian(error[:, hip]):7.1f}  {first}")
        return
    rig, frames, truth = render(args.frames, args.cameras, args.seed)
    unrefined, _, _ = closed_loop(rig, frames, refine=False)
    refined, _, no_consensus = closed_loop(rig, frames, refine=True)
    share = no_consensus.mean(axis=0)
    e_raw = np.linalg.norm(unrefined - truth, axis=-1) * 1e3
    e_ref = np.linalg.norm(refined - truth, axis=-1) * 1e3
    print(f"{args.frames} frames, {args.cameras} cameras, scene seed {args.seed}: median 3D error, mm")
    print(f"{'landmark':>16s} {'unrefined':>9s} {'refined':>8s} {'no-RANSAC':>9s}")
    for j, name in enumerate(MACAQUE.landmarks):
        print(f"{name:>16s} {np.nanmedian(e_raw[:, j]):9.1f} {np.nanmedian(e_ref[:, j]):8.1f} {share[j]:9.0%}")
    print(f"{'all':>16s} {np.nanmedian(e_raw):9.1f} {np.nanmedian(e_ref):8.1f}")


if __name__ == "__main__":
    main()
