"""The demo's picture: a few views of one trigger index, the published 3D pose reprojected
onto each (green skeleton) and the ground truth's landmarks (red crosses)."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from acquisition.studio import RenderedFrameSource, Scene
from acquisition.studio.overlay import draw_overlay, to_bgr
from inference.geometry import Rig
from inference.geometry.atomic_write import write_bytes_atomic

TRUTH_BGR = (40, 40, 230)
MAX_WIDTH = 960


def _central_views(rig: Rig, truth: np.ndarray, views: int) -> list[int]:
    """The ``views`` cameras where the true landmarks' centre lies nearest the image centre."""
    sizes = np.array([c.size for c in rig], dtype=np.float64)  # (V, 2)
    with np.errstate(invalid="ignore"):
        centre = np.nanmean(np.where(np.isfinite(truth), truth, np.nan), axis=1)  # (V, 2)
    offset = np.linalg.norm((centre - sizes / 2) / sizes, axis=1)
    offset[~np.isfinite(offset)] = np.inf
    return sorted(np.argsort(offset, kind="stable")[: min(views, len(rig))].tolist())


def write_pose_picture(
    path: pathlib.Path,
    scene: Scene,
    rig: Rig,
    trigger_index: int,
    positions: np.ndarray,
    *,
    views: int = 4,
    caption: str = "",
) -> pathlib.Path:
    """A 2 x 2 (or 1 x N) grid PNG of the ``views`` cameras that see the animal nearest
    their image centre at ``trigger_index``, in the rig's order."""
    source = RenderedFrameSource(scene, rig)
    frame = trigger_index % scene.n_frames
    estimate = rig.project(np.asarray(positions, dtype=np.float64))  # (V, J, 2)
    truth = rig.project(scene.points3d[frame, 0])
    chosen = _central_views(rig, truth, views)
    tiles = []
    for v in chosen:
        bgr = to_bgr(np.array(source.frame(v, trigger_index)), source.pixel_format)
        for x, y in truth[v]:
            if np.isfinite(x) and np.isfinite(y):
                cv2.drawMarker(bgr, (round(x), round(y)), TRUTH_BGR, cv2.MARKER_CROSS, 9, 1, cv2.LINE_AA)
        draw_overlay(bgr, estimate[v][None], np.isfinite(estimate[v]).all(axis=1)[None])
        cv2.putText(bgr, f"{rig.names[v]}  trigger index {trigger_index}", (8, 22),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(bgr)
    if len(tiles) == 4:
        grid = np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])])
    else:
        grid = np.hstack(tiles)
    if caption:
        band = np.zeros((32, grid.shape[1], 3), np.uint8)
        cv2.putText(band, caption, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        grid = np.vstack([grid, band])
    if grid.shape[1] > MAX_WIDTH:  # a picture for a README, not a frame to measure on
        factor = MAX_WIDTH / grid.shape[1]
        grid = cv2.resize(grid, (MAX_WIDTH, round(grid.shape[0] * factor)), interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", grid, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode the picture for {path}")
    write_bytes_atomic(path, png.tobytes())
    return path
