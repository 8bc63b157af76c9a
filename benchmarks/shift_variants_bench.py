"""Candidate fixes for the p95 move under shifted detections, tried against the defaults.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/shift_variants_bench.py [--frames 300]

The data of ``real_rig_bench.py`` (same seed, same six lab-like data sets). Issue 9 asks
that, when 20 % of one view's detections are shifted 50-150 px, the p95 move at the
defaults is below the Pose2Sim-style method's, while coverage stays >= 0.99, the median
move <= 15 mm and bone-length variation and acceleration no worse than plain DLT's. This
script measures candidate remedies without changing the library, so that a remedy is put
in the kernels (both backends) only once it is shown to meet every goal. ``defaults`` is
the library as it is, with step 4b (the frame's evidence about each view,
``ransac_common``), the one remedy adopted: the p95 is lower than the Pose2Sim-style
method's on the four 4-camera data sets. ``before step 4b`` is the library without it
(the NumPy backend with the step's penalty set to 0, which makes the redraw rank exactly
as the first pass did); the ``4b ...`` rows patch the step's constants in the NumPy
backend for the run. The other remedies, tried on top of the defaults:

- ``min_inliers=3``: a 3-view consensus where 3 or more views are present;
- LO inside the loop: every two-view hypothesis is refined (inliers -> weighted least
  squares, twice) before it is scored (LO-RANSAC), NumPy backend patched for the run;
- per-sequence robust scale: a first pass at the defaults, then the threshold set to k x
  the median angular residual of the sequence's inlier views;
- a lower threshold (16 mrad), trimming the worst inlier of a 4+-view consensus, and
  Cauchy reweighting of the inliers (IRLS): aimed at the 6-camera rings, where the shifted
  view is taken into the consensus;
- leave-one-out: where 4 or more views agree, the inlier whose residual at the fit of the
  other inliers is largest is dropped if that residual exceeds a limit (a shifted view
  that pulled the fit toward itself far enough to pass the threshold);
- 3-view fallback: where the best fit has 2 inliers but 3 or more views are present, the
  best 3-view subset whose residuals are all under k x the threshold replaces it
  (``else NaN``: and a pair with no such subset is dropped); ``ambiguous-pair``: only
  where two or more view pairs each fit their own two views, dropping those it cannot
  resolve.

Figures per data set as in ``real_rig_bench.py``; the summary says which goals hold.
``oracle`` is not a method: the defaults with the shifted detections removed instead of
shifted, i.e. the move that even a perfect detection of the shifted view leaves (the fit
loses that view's evidence); where it is above the Pose2Sim-style method's p95, no
rejection rule on top of our estimator can get under it.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import sys
import time

import numpy as np

import inference.geometry.ransac_numpy as ransac_numpy
from inference.geometry import triangulate, warm_up
from inference.geometry.triangulation import DEFAULT_THRESHOLD_MRAD

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import real_rig_bench as bench  # the benchmark beside this one


def _lo_ransac(arrays, xs, ys, ws, usable, t2, max_hypotheses, outlier_weights=None):
    """``ransac_numpy.ransac`` with each hypothesis locally optimised before it is scored."""
    r = ransac_numpy
    cam, pairs = arrays.cameras, arrays.pairs
    n_rows = xs.shape[0]
    n_valid = usable.sum(1)
    x32, y32, w32 = xs.astype(np.float32), ys.astype(np.float32), ws.astype(np.float32)
    o32 = w32 if outlier_weights is None else outlier_weights.astype(np.float32)
    t2f = np.float32(t2)
    chosen, filled = r._first_valid_pairs(usable, pairs, max_hypotheses)
    best = np.zeros((n_rows, 3))
    best_cost = np.full(n_rows, np.inf)
    best_count = np.full(n_rows, -1, dtype=np.int64)
    found = np.zeros(n_rows, dtype=bool)
    budget = np.full(n_rows, max_hypotheses, dtype=np.int64)
    for slot in range(max_hypotheses):
        rows = np.flatnonzero(filled[:, slot] & (slot < budget) & (n_valid >= 2))
        if rows.size == 0:
            break
        a, b = pairs[chosen[rows, slot], 0], pairs[chosen[rows, slot], 1]
        points, ok = r._midpoints(cam, a, xs[rows, a], ys[rows, a], b, xs[rows, b], ys[rows, b])
        rows, points = rows[ok], points[ok]
        refined, _, count = r.local_optimise(
            cam, xs[rows], ys[rows], ws[rows], usable[rows], points, t2, np.full(rows.size, 2)
        )
        points = np.where((count > 0)[:, None], refined, points)
        cost, count = r._msac(
            arrays.scoring, x32[rows], y32[rows], w32[rows], usable[rows], points, t2f, o32[rows]
        )
        better = (count > best_count[rows]) | (
            (count == best_count[rows]) & (cost < best_cost[rows])
        )
        rows, points, cost, count = rows[better], points[better], cost[better], count[better]
        best[rows], best_cost[rows], best_count[rows], found[rows] = points, cost, count, True
        budget[rows] = r._required_hypotheses(count, n_valid[rows], max_hypotheses)
    return best, found


@contextlib.contextmanager
def _lo_in_loop():
    original = ransac_numpy.ransac
    ransac_numpy.ransac = _lo_ransac
    try:
        yield
    finally:
        ransac_numpy.ransac = original


def _focals(rig) -> np.ndarray:
    return np.array([cam.matrix[0, 0] for cam in rig])


def _refit_without(rig, first, p2, c2, chosen, view):
    """Where ``chosen`` (F, J), the inliers of ``first`` less the inlier ``view`` (F, J)
    refitted by weighted DLT; elsewhere ``first``'s points."""
    mask = first.inliers.copy()
    frames, joints = np.nonzero(chosen)
    mask[frames, view[frames, joints], joints] = False
    refitted = triangulate(p2, rig, np.where(mask, c2, 0.0), mode="dlt").points3d
    return np.where(chosen[..., None], refitted, first.points3d)


def defaults(rig, skeleton, p, c, **kwargs):
    return triangulate(p, rig, c, skeleton=skeleton, **kwargs).points3d


@contextlib.contextmanager
def _patched(**constants):
    """Step 4b's constants changed in the NumPy backend for the duration."""
    saved = {name: getattr(ransac_numpy, name) for name in constants}
    for name, value in constants.items():
        setattr(ransac_numpy, name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(ransac_numpy, name, value)


def step_4b(**constants):
    def method(rig, skeleton, p, c):
        with _patched(**constants):
            return defaults(rig, skeleton, p, c, backend="numpy")

    return method


def leave_one_out(limit_mrad):
    """Where 4 or more views agree, drop the inlier whose residual at the fit of the other
    inliers is largest, if it exceeds ``limit_mrad``, and refit."""

    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        p2, c2 = first.relabel(p), first.relabel(c)
        focals = _focals(rig)
        worst = np.full(first.n_inliers.shape, -1.0)
        worst_view = np.zeros(first.n_inliers.shape, dtype=np.int64)
        for v in range(p.shape[1]):
            others = first.inliers.copy()
            others[:, v] = False
            fitted = triangulate(p2, rig, np.where(others, c2, 0.0), mode="dlt").points3d
            residual = bench._view_errors(fitted, p2, rig)[:, v] / focals[v] * 1000.0
            residual = np.where(first.inliers[:, v] & (first.n_inliers >= 4), residual, -1.0)
            larger = residual > worst
            worst = np.where(larger, residual, worst)
            worst_view = np.where(larger, v, worst_view)
        return _refit_without(rig, first, p2, c2, worst > limit_mrad, worst_view)

    return method


def lo_in_loop(min_inliers):
    def method(rig, skeleton, p, c):
        with _lo_in_loop():
            return defaults(rig, skeleton, p, c, backend="numpy", min_inliers=min_inliers)

    return method


def robust_scale(k):
    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        errors = bench._view_errors(first.points3d, first.relabel(p), rig)
        mrad = errors / _focals(rig)[None, :, None] * 1000.0
        threshold = k * float(np.median(mrad[first.inliers]))
        return defaults(rig, skeleton, p, c, threshold_mrad=threshold)

    return method


def three_view_fallback(k, drop_unresolved):
    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        points = first.points3d.copy()
        candidates = (first.n_inliers == 2) & (first.n_present >= 3)
        p2, c2 = first.relabel(p), first.relabel(c)
        present = np.isfinite(p2[..., 0]) & (c2 > 0)
        limit_px = (k * DEFAULT_THRESHOLD_MRAD / 1000.0 * _focals(rig))[None, :, None]
        n_views = p.shape[1]
        best_cost = np.full(points.shape[:2], np.inf)
        best = np.full(points.shape, np.nan)
        for subset in itertools.combinations(range(n_views), 3):
            chosen = np.zeros(n_views, dtype=bool)
            chosen[list(subset)] = True
            fitted = triangulate(p2, rig, np.where(chosen[None, :, None], c2, 0.0), mode="dlt")
            normalised = bench._view_errors(fitted.points3d, p2, rig) / limit_px
            complete = (present & chosen[None, :, None]).sum(axis=1) == 3
            within = np.where(chosen[None, :, None], normalised < 1.0, True).all(axis=1)
            cost = np.where(chosen[None, :, None], normalised**2, 0.0).sum(axis=1)
            better = candidates & complete & within & (cost < best_cost)
            best_cost = np.where(better, cost, best_cost)
            best = np.where(better[..., None], fitted.points3d, best)
        replaced = candidates & np.isfinite(best_cost)
        points[replaced] = best[replaced]
        if drop_unresolved:
            points[candidates & ~replaced] = np.nan
        return points

    return method


def ambiguous_pair_fallback(k):
    """The 3-view fallback only where two or more view pairs each fit their own two views
    (the pair is ambiguous); an ambiguous point with no 3-view subset is dropped."""
    fallback = three_view_fallback(k, False)

    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        points = first.points3d.copy()
        candidates = (first.n_inliers == 2) & (first.n_present >= 3)
        p2, c2 = first.relabel(p), first.relabel(c)
        present = np.isfinite(p2[..., 0]) & (c2 > 0)
        limit_px = (DEFAULT_THRESHOLD_MRAD / 1000.0 * _focals(rig))[None, :, None]
        n_views = p.shape[1]
        consistent = np.zeros(points.shape[:2], dtype=np.int64)
        for pair in itertools.combinations(range(n_views), 2):
            chosen = np.zeros(n_views, dtype=bool)
            chosen[list(pair)] = True
            fitted = triangulate(p2, rig, np.where(chosen[None, :, None], c2, 0.0), mode="dlt")
            within = bench._view_errors(fitted.points3d, p2, rig) < limit_px
            complete = (present & chosen[None, :, None]).sum(axis=1) == 2
            consistent += complete & np.where(chosen[None, :, None], within, True).all(axis=1)
        ambiguous = candidates & (consistent >= 2)
        replacement = fallback(rig, skeleton, p, c)
        replaced = ambiguous & np.any(replacement != first.points3d, axis=-1)
        points[replaced] = replacement[replaced]
        points[ambiguous & ~replaced] = np.nan
        return points

    return method


def trim_worst_inlier(limit_mrad):
    """Where 4 or more views agree, refit without the worst inlier if it errs over the limit."""

    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        p2, c2 = first.relabel(p), first.relabel(c)
        mrad = bench._view_errors(first.points3d, p2, rig) / _focals(rig)[None, :, None] * 1000.0
        residual = np.where(first.inliers, mrad, -1.0)
        worst = residual.argmax(axis=1)
        chosen = (first.n_inliers >= 4) & (residual.max(axis=1) > limit_mrad)
        return _refit_without(rig, first, p2, c2, chosen, worst)

    return method


def cauchy_irls(scale_mrad, rounds=3):
    """Where 3 or more views agree, reweight the inliers by 1 / (1 + (r / scale)^2) and refit."""

    def method(rig, skeleton, p, c):
        first = triangulate(p, rig, c, skeleton=skeleton)
        p2, c2 = first.relabel(p), first.relabel(c)
        chosen = (first.n_inliers >= 3)[..., None]
        points = first.points3d
        for _ in range(rounds):
            mrad = bench._view_errors(points, p2, rig) / _focals(rig)[None, :, None] * 1000.0
            weight = np.nan_to_num(1.0 / (1.0 + (mrad / scale_mrad) ** 2))
            refitted = triangulate(p2, rig, np.where(first.inliers, c2 * weight, 0.0), mode="dlt")
            points = np.where(chosen, refitted.points3d, points)
        return points

    return method


def object_space_weights(rig, skeleton, p, c):
    """Where 3 or more views agree, refit the inliers with each view's residual in metres at
    the point (pixels x depth / focal) instead of pixels: every view counts alike however
    close it is, the weighting of a detector whose pixel error grows with the subject's
    apparent size (a top-down model's crop is scaled to the subject)."""
    first = triangulate(p, rig, c, skeleton=skeleton)
    p2, c2 = first.relabel(p), first.relabel(c)
    px_per_m = np.stack(  # (F, V, J)
        [cam.focal / cam.world_to_camera(first.points3d)[..., 2] for cam in rig], axis=1
    )
    weight = np.nan_to_num(1.0 / px_per_m**2)
    refitted = triangulate(p2, rig, np.where(first.inliers, c2 * weight, 0.0), mode="dlt")
    return np.where((first.n_inliers >= 3)[..., None], refitted.points3d, first.points3d)


VARIANTS = {
    "defaults": defaults,
    "before step 4b": step_4b(TRUSTED_VIEW_PENALTY=0.0),
    "4b penalty 0.5": step_4b(TRUSTED_VIEW_PENALTY=0.5),
    "4b penalty 2": step_4b(TRUSTED_VIEW_PENALTY=2.0),
    "4b suspect at 2": step_4b(SUSPECT_MIN_REJECTIONS=2),
    "4b suspect at 4": step_4b(SUSPECT_MIN_REJECTIONS=4),
    "leave-one-out > 20 mrad": leave_one_out(20.0),
    "leave-one-out > 25 mrad": leave_one_out(25.0),
    "min_inliers=3": lambda rig, s, p, c: defaults(rig, s, p, c, min_inliers=3),
    "threshold 16 mrad": lambda rig, s, p, c: defaults(rig, s, p, c, threshold_mrad=16.0),
    "trim worst > 10 mrad": trim_worst_inlier(10.0),
    "Cauchy IRLS 10 mrad": cauchy_irls(10.0),
    "LO in loop": lo_in_loop(2),
    "LO in loop, min_in 3": lo_in_loop(3),
    "robust scale k=3": robust_scale(3.0),
    "robust scale k=4": robust_scale(4.0),
    "3-view fallback 1.25x": three_view_fallback(1.25, False),
    "3-view fallback 1.5x": three_view_fallback(1.5, False),
    "3-view fallback 2x": three_view_fallback(2.0, False),
    "fallback 1.5x else NaN": three_view_fallback(1.5, True),
    "ambiguous-pair fb 2x": ambiguous_pair_fallback(2.0),
    "object-space weights": object_space_weights,
}


def run(n_frames: int) -> None:
    warm_up()
    rng = np.random.default_rng(bench.SEED + 1)
    data = []
    for name, rig, skeleton, truth in bench.scenarios(n_frames):
        points2d, confidence = bench.detect(rig, truth, rng)
        data.append(
            (name, rig, skeleton, truth, points2d, confidence, bench.shift_one_view(points2d, rng))
        )

    def evaluate(method):
        out = []
        for _name, rig, skeleton, truth, p, c, shifted in data:
            clean_out, shifted_out = method(rig, skeleton, p, c), method(rig, skeleton, shifted, c)
            out.append(bench.figures(skeleton, rig, truth, (p, c), shifted, clean_out, shifted_out))
        return out

    dlt = evaluate(lambda rig, s, p, c: bench.svd_dlt(p, rig, np.isfinite(p[..., 0]) & (c > 0)))
    pose2sim = evaluate(lambda rig, s, p, c: bench.pose2sim_style(p, c, rig))
    names = [d[0].replace("/", " ") for d in data]
    print("p95 move (mm) per data set; Pose2Sim-style first")
    print(f"{'variant':24s} " + " ".join(f"{n:>17s}" for n in names))
    print(f"{'Pose2Sim-style':24s} " + " ".join(f"{f['move_p95_mm']:17.1f}" for f in pose2sim))
    oracle = []
    for _name, rig, skeleton, truth, p, c, shifted in data:
        present = np.isfinite(p[..., 0]) & (c > 0)
        removed = np.where(np.any(shifted != p, axis=-1) & present, 0.0, c)
        clean_out = defaults(rig, skeleton, p, c)
        removed_out = defaults(rig, skeleton, p, removed)
        oracle.append(bench.figures(skeleton, rig, truth, (p, c), shifted, clean_out, removed_out))
    print(f"{'oracle':24s} " + " ".join(f"{f['move_p95_mm']:17.1f}" for f in oracle))
    summary = []
    for label, method in VARIANTS.items():
        started = time.process_time()
        table = evaluate(method)
        cpu = time.process_time() - started
        print(f"{label:24s} " + " ".join(f"{f['move_p95_mm']:17.1f}" for f in table))
        summary.append((label, table, cpu))
    print(
        f"\n{'variant':24s} {'min cover':>9s} {'max med mv':>10s} {'p95<P2S':>7s} "
        f"{'mean p95':>8s} {'bone<=DLT':>9s} {'accel<=DLT':>10s} {'clean mm':>8s} {'CPU s':>6s}"
    )
    for label, table, cpu in summary:
        wins = sum(
            f["move_p95_mm"] < q["move_p95_mm"] for f, q in zip(table, pose2sim, strict=True)
        )
        bone = sum(f["bone_var"] <= d["bone_var"] for f, d in zip(table, dlt, strict=True))
        accel = sum(f["accel_mm"] <= d["accel_mm"] for f, d in zip(table, dlt, strict=True))
        print(
            f"{label:24s} {min(f['coverage'] for f in table):9.3f} "
            f"{max(f['move_med_mm'] for f in table):10.2f} {wins:5d}/6 "
            f"{np.mean([f['move_p95_mm'] for f in table]):8.1f} {bone:7d}/6 {accel:8d}/6 "
            f"{np.mean([f['err_mm'] for f in table]):8.2f} {cpu:6.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=bench.SEED, help="seed of the data sets")
    parser.add_argument("--only", nargs="+", metavar="VARIANT", help="run only these variants")
    args = parser.parse_args()
    bench.SEED = args.seed
    if args.only:
        unknown = sorted(set(args.only) - set(VARIANTS))
        if unknown:
            parser.error(f"unknown variant(s) {unknown}; known: {sorted(VARIANTS)}")
        for name in set(VARIANTS) - set(args.only) - {"defaults"}:
            del VARIANTS[name]
    print(f"seed {bench.SEED}, {args.frames} frames a data set")
    run(args.frames)


if __name__ == "__main__":
    main()
