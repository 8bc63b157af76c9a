"""The paper's way: structure from motion over a large textured static object.

One image a camera of an object covered in non-repeating texture. SIFT features
(OpenCV) are matched between every pair of cameras (ratio test, then an essential-matrix
RANSAC on undistorted points), chained into tracks, and the rig is grown incrementally:
the best-matched pair first (relative pose from the essential matrix), then every other
camera by PnP on the tracks already triangulated. Everything (camera poses, object
points, optionally intrinsics) is then bundle-adjusted together with a robust loss (each
residual weighted by its keypoint's size, see FEATURE_SIZE_KNEE_PX), and
the scale is set from one known distance between two marked points on the object.
The world is the first registered camera's frame.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from inference.calibration.bundle_adjustment import bundle_adjust, pose_to_vectors
from inference.calibration.camera_graph import DisconnectedCamerasError
from inference.calibration.studio_frame import transform_cameras, triangulate_marks
from inference.geometry import Camera

SIFT_FEATURES = 6000
RATIO_TEST = 0.75
# Essential-matrix RANSAC threshold and the outlier cut after bundle adjustment (px).
RANSAC_THRESHOLD_PX = 1.5
OUTLIER_PX = 3.0
MIN_PAIR_INLIERS = 40
MIN_PNP_POINTS = 12
FIRST_PASS_EVALUATIONS = 30
# SIFT localises a keypoint the worse the larger its scale: on the rendered studio box
# the error (against the truth) was 0.22 px below size 3.5, 0.32 px at 5-8, 0.49 px at
# 8-16, 0.82 px above (about hypot(0.2 px, 0.045 size)), and it is systematic (a blob on
# an oblique face), so it does not average away. Each residual is divided by
# hypot(1, size / FEATURE_SIZE_KNEE_PX), its uncertainty relative to a small keypoint's.
FEATURE_SIZE_KNEE_PX = 4.4


@dataclass(frozen=True)
class SfmResult:
    cameras: tuple[Camera, ...]
    points: np.ndarray  # (N, 3) object points, world frame (metres once scaled)
    camera_rms_px: np.ndarray  # (C,)
    camera_points: np.ndarray  # (C,) object points each camera saw
    pair_inliers: np.ndarray  # (C, C) verified matches per camera pair
    rms_px: float
    scale: float  # the factor the known distance applied
    seconds: float


@dataclass
class _Features:
    normalised: np.ndarray  # (K, 2) undistorted normalised coordinates
    pixels: np.ndarray  # (K, 2)
    descriptors: np.ndarray  # (K, 128)
    sizes: np.ndarray  # (K,) keypoint diameters (px)


def _features(camera: Camera, image: np.ndarray, max_features: int) -> _Features:
    sift = cv2.SIFT_create(nfeatures=max_features)
    keypoints, descriptors = sift.detectAndCompute(image, None)
    if descriptors is None or len(keypoints) < MIN_PAIR_INLIERS:
        return _Features(
            np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0)
        )
    pixels = np.array([k.pt for k in keypoints], dtype=np.float64)
    sizes = np.array([k.size for k in keypoints], dtype=np.float64)
    return _Features(camera.undistort(pixels), pixels, descriptors, sizes)


def _match(a: _Features, b: _Features, focal: float) -> np.ndarray:
    """(M, 2) verified keypoint index pairs between two images."""
    if len(a.descriptors) < MIN_PAIR_INLIERS or len(b.descriptors) < MIN_PAIR_INLIERS:
        return np.zeros((0, 2), np.intp)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(a.descriptors, b.descriptors, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO_TEST * m[1].distance]
    if len(good) < MIN_PAIR_INLIERS:
        return np.zeros((0, 2), np.intp)
    pairs = np.array([(m.queryIdx, m.trainIdx) for m in good], dtype=np.intp)
    # One keypoint of b may be claimed twice: keep pairs whose b index is unique.
    _, first, counts = np.unique(pairs[:, 1], return_index=True, return_counts=True)
    pairs = pairs[np.sort(first[counts == 1])]
    if len(pairs) < MIN_PAIR_INLIERS:
        return np.zeros((0, 2), np.intp)
    e, mask = cv2.findEssentialMat(
        a.normalised[pairs[:, 0]],
        b.normalised[pairs[:, 1]],
        np.eye(3),
        method=cv2.RANSAC,
        prob=0.999,
        threshold=RANSAC_THRESHOLD_PX / focal,
    )
    if e is None or mask is None:
        return np.zeros((0, 2), np.intp)
    return pairs[mask.ravel().astype(bool)]


def _tracks(
    n_features: Sequence[int], matches: dict[tuple[int, int], np.ndarray]
) -> list[dict[int, int]]:
    """Union-find over (camera, keypoint) nodes; a track is {camera: keypoint}, consistent ones only."""
    offsets = np.concatenate([[0], np.cumsum(n_features)])
    parent = np.arange(int(offsets[-1]))

    def find(x: int) -> int:
        root = x
        while parent[root] != root:
            root = parent[root]
        while parent[x] != root:
            parent[x], x = root, parent[x]
        return root

    for (i, j), pairs in matches.items():
        for ka, kb in pairs:
            ra, rb = find(int(offsets[i] + ka)), find(int(offsets[j] + kb))
            if ra != rb:
                parent[rb] = ra
    groups: dict[int, list[int]] = {}
    for node in range(int(offsets[-1])):
        groups.setdefault(find(node), []).append(node)
    tracks = []
    for nodes in groups.values():
        if len(nodes) < 2:
            continue
        cams = np.searchsorted(offsets, np.array(nodes), side="right") - 1
        if len(set(cams.tolist())) != len(nodes):  # two keypoints in one camera: ambiguous
            continue
        tracks.append({int(c): int(n - offsets[c]) for c, n in zip(cams, nodes, strict=True)})
    return tracks


def _triangulate(
    poses: dict[int, tuple[np.ndarray, np.ndarray]], obs: dict[int, np.ndarray]
) -> np.ndarray | None:
    """DLT of normalised observations {camera: (2,)} in registered cameras; None if degenerate."""
    rows = []
    for c, xy in obs.items():
        r, t = poses[c]
        p = np.hstack([r, t[:, None]])
        rows += [xy[0] * p[2] - p[0], xy[1] * p[2] - p[1]]
    _, _, vt = np.linalg.svd(np.array(rows))
    h = vt[-1]
    if abs(h[3]) < 1e-12:
        return None
    x = h[:3] / h[3]
    for c in obs:  # in front of every camera
        r, t = poses[c]
        if (r @ x + t)[2] <= 0:
            return None
    return x


def calibrate_from_features(
    intrinsics: Sequence[Camera],
    images: Sequence[np.ndarray],
    *,
    marks: tuple[dict[str, np.ndarray], dict[str, np.ndarray], float] | None = None,
    refine_intrinsics: bool = False,
    max_features: int = SIFT_FEATURES,
    weight_by_scale: bool = True,
) -> SfmResult:
    """Poses of every camera from one image each of a textured static object.

    ``marks`` = (pixels of point A {camera: (u, v)}, pixels of point B, distance A-B in
    metres) sets the scale; without it the rig is up to scale (first two cameras 1 apart).
    ``weight_by_scale`` trusts small keypoints more (see FEATURE_SIZE_KNEE_PX); False
    weighs every feature alike (as before, for comparison).
    """
    started = time.perf_counter()
    cams = list(intrinsics)
    names = [c.name for c in cams]
    if len(images) != len(cams):
        raise ValueError(f"got {len(images)} images for {len(cams)} cameras")
    for c, image in zip(cams, images, strict=True):
        if (image.shape[1], image.shape[0]) != tuple(c.size):
            raise ValueError(
                f"camera {c.name!r}: image is {image.shape[1]}x{image.shape[0]}, expected {c.size[0]}x{c.size[1]}"
            )
    feats = [_features(c, im, max_features) for c, im in zip(cams, images, strict=True)]
    focal = float(np.median([c.focal for c in cams]))
    n = len(cams)
    matches: dict[tuple[int, int], np.ndarray] = {}
    inliers = np.zeros((n, n), dtype=np.int64)
    for i, j in itertools.combinations(range(n), 2):
        m = _match(feats[i], feats[j], focal)
        if len(m) >= MIN_PAIR_INLIERS:
            matches[(i, j)] = m
            inliers[i, j] = inliers[j, i] = len(m)
    tracks = _tracks([len(f.normalised) for f in feats], matches)

    # Incremental registration, from the best pair.
    if not matches:
        raise DisconnectedCamerasError(
            "no camera pair shares enough matched features of the object; is it textured and in view?"
        )
    a, b = max(matches, key=lambda k: len(matches[k]))
    m = matches[(a, b)]
    pa, pb = feats[a].normalised[m[:, 0]], feats[b].normalised[m[:, 1]]
    e, _ = cv2.findEssentialMat(
        pa, pb, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=RANSAC_THRESHOLD_PX / focal
    )
    _, r_ab, t_ab, _ = cv2.recoverPose(e[:3], pa, pb, np.eye(3))
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {
        a: (np.eye(3), np.zeros(3)),
        b: (r_ab, t_ab.reshape(3)),
    }
    points: dict[int, np.ndarray] = {}

    def triangulate_new() -> None:
        for k, track in enumerate(tracks):
            if k in points:
                continue
            seen = {c: feats[c].normalised[kp] for c, kp in track.items() if c in poses}
            if len(seen) >= 2:
                x = _triangulate(poses, seen)
                if x is not None:
                    points[k] = x

    triangulate_new()
    while len(poses) < n:
        best, best_count = None, 0
        for c in range(n):
            if c in poses:
                continue
            count = sum(1 for k, t in enumerate(tracks) if c in t and k in points)
            if count > best_count:
                best, best_count = c, count
        if best is None or best_count < MIN_PNP_POINTS:
            break
        ks = [k for k, t in enumerate(tracks) if best in t and k in points]
        obj = np.array([points[k] for k in ks])
        img = np.array([feats[best].normalised[tracks[k][best]] for k in ks])
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj,
            img,
            np.eye(3),
            None,
            reprojectionError=2.0 * RANSAC_THRESHOLD_PX / focal,
            iterationsCount=500,
        )
        if not ok or inl is None or len(inl) < MIN_PNP_POINTS:
            break
        r, _ = cv2.Rodrigues(rvec)
        poses[best] = (r, tvec.reshape(3))
        triangulate_new()
    missing = [names[c] for c in range(n) if c not in poses]
    if missing:
        raise DisconnectedCamerasError(
            f"camera(s) {', '.join(map(repr, missing))} share too few matched object features with the "
            f"others to be placed; expected each to see the textured object together with a neighbour"
        )

    # Bundle adjustment of every camera and point, then again without the outliers.
    order = sorted(points)
    point_index = {k: i for i, k in enumerate(order)}
    rows = [(c, point_index[k], feats[c].pixels[kp]) for k in order for c, kp in tracks[k].items()]
    ci = np.array([r[0] for r in rows], dtype=np.intp)
    pi = np.array([r[1] for r in rows], dtype=np.intp)
    px = np.array([r[2] for r in rows])
    sizes = np.array([feats[c].sizes[kp] for k in order for c, kp in tracks[k].items()])
    sigma = np.hypot(1.0, sizes / FEATURE_SIZE_KNEE_PX) if weight_by_scale else np.ones(len(rows))
    posed = [
        Camera(
            c.name,
            c.size,
            c.matrix,
            c.distortion,
            pose_to_vectors(*poses[i])[0],
            poses[i][1],
            c.fisheye,
        )
        for i, c in enumerate(cams)
    ]
    xyz = np.array([points[k] for k in order])
    zeros = np.zeros((len(order), 3))
    keep = np.ones(len(ci), dtype=bool)
    # A short first pass only needs to expose the outliers; the second converges without them.
    for max_nfev in (FIRST_PASS_EVALUATIONS, None):
        used = keep.copy()
        result = bundle_adjust(
            posed,
            zeros,
            xyz,
            ci[used],
            pi[used],
            np.zeros((int(used.sum()), 3)),
            px[used],
            fixed_camera=a,
            points_only=True,
            refine_intrinsics=refine_intrinsics,
            scale_anchor=(a, b, float(np.linalg.norm(posed[a].center - posed[b].center))),
            pixel_sigma=sigma[used],
            **({} if max_nfev is None else {"max_nfev": max_nfev}),
        )
        posed, xyz = list(result.cameras), result.view_tvecs
        err = np.full(len(ci), np.inf)
        err[used] = np.linalg.norm(result.residuals_px, axis=1)
        keep = err < OUTLIER_PX
    inlier = np.linalg.norm(result.residuals_px, axis=1) < OUTLIER_PX
    residuals = result.residuals_px[inlier]
    final_ci = ci[used][inlier]

    scale = 1.0
    if marks is not None:
        pixels_a, pixels_b, distance_m = marks
        if not distance_m > 0:
            raise ValueError(f"the known distance must be > 0 metres, got {distance_m}")
        pa, pb = triangulate_marks(posed, pixels_a), triangulate_marks(posed, pixels_b)
        measured = float(np.linalg.norm(pa - pb))
        if measured < 1e-9:
            raise ValueError(
                "the two marked points triangulate to one place; mark two distinct points"
            )
        scale = distance_m / measured
        posed = transform_cameras(posed, np.eye(3), np.zeros(3), scale)
        xyz = xyz * scale
    sq = np.sum(residuals**2, axis=1)
    per = np.sqrt(
        np.bincount(final_ci, weights=sq, minlength=n)
        / np.maximum(np.bincount(final_ci, minlength=n), 1)
    )
    return SfmResult(
        cameras=tuple(posed),
        points=xyz,
        camera_rms_px=per,
        camera_points=np.bincount(final_ci, minlength=n),
        pair_inliers=inliers,
        rms_px=float(np.sqrt(np.mean(sq))),
        scale=scale,
        seconds=time.perf_counter() - started,
    )
