"""Render a scene to a folder: PNG frames per camera, the calibration, the ground truth.

Layout (``oms sim render``)::

    DIR/calibration.toml            the rig (Rig.save)
    DIR/ground_truth.npz            points2d (F, V, J, 2), visible (F, V, J), points3d (F, J, 3),
                                    actions (F,) + action_names, camera_names (V), ...
    DIR/<camera name>/<frame:06d>.png
    DIR/overlay/<camera name>/<frame:06d>.png   with --overlay

``points2d``/``visible``/``points3d``/``actions`` are the first animal's; with two
animals ``points2d_all`` (F, V, A, J, 2), ``visible_all`` (F, V, A, J), ``points3d_all``
(F, A, J, 3) and ``actions_all`` (F, A) hold every animal's.
"""

from __future__ import annotations

import logging
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio.ground_truth import (
    OWN_PART_RADII,
    VISIBILITY_TOLERANCE_M,
    scene_ground_truth,
)
from acquisition.studio.overlay import draw_overlay, to_bgr
from acquisition.studio.render import StudioRenderer
from acquisition.studio.scene import Scene
from inference.geometry.atomic_write import atomic_write, write_bytes_atomic
from inference.geometry.rig import Rig
from inference.geometry.skeleton import MACAQUE

logger = logging.getLogger(__name__)


CALIBRATION_NAME = "calibration.toml"
GROUND_TRUTH_NAME = "ground_truth.npz"
OVERLAY_FOLDER = "overlay"


@dataclass(frozen=True)
class ExportSummary:
    frames: int
    cameras: int
    seconds: float
    written: tuple[str, ...] = ()  # what was written into the folder, as the operator reads it

    @property
    def frames_per_second(self) -> float:
        return self.frames * self.cameras / self.seconds if self.seconds > 0 else float("inf")


def prepare_output_folder(out: pathlib.Path, *, force: bool) -> None:
    """Create ``out``; refuse a non-empty one unless ``force``. Every refusal is a ValueError."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {str(out)!r} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"output folder {str(out)!r} is not empty; pass --force to write into it")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output folder {str(out)!r}: {exc.strerror}") from None


def _check_folder_names(rig: Rig) -> None:
    """Camera names become folder names: refuse any that would leave the output folder."""
    for name in rig.names:
        if name in (".", "..", OVERLAY_FOLDER) or "/" in name or "\\" in name or not name.isprintable():
            raise ValueError(f"camera name {name!r} cannot be used as an output folder name")


def _write_png(path: pathlib.Path, image: np.ndarray) -> None:
    # Encoded in memory, then written whole: no half PNG for a reader that starts early.
    # Frames can be rendered again, so they skip the fsync a calibration gets.
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {str(path)!r} as PNG")
    write_bytes_atomic(path, encoded.tobytes(), durable=False)


def save_ground_truth(
    path: pathlib.Path, scene: Scene, rig: Rig, points2d: np.ndarray, visible: np.ndarray
) -> None:
    """Write the npz of the module docstring from ``scene_ground_truth``'s arrays."""
    arrays: dict[str, np.ndarray] = {
        "points2d": points2d[:, :, 0],
        "visible": visible[:, :, 0],
        "points3d": scene.points3d[:, 0],
        "actions": scene.actions[:, 0],
        "action_names": np.array(scene.action_names),
        "camera_names": np.array(rig.names),
        "landmark_names": np.array(MACAQUE.landmarks),
        "edges": np.array(MACAQUE.edges),
        "masses_kg": np.array([s.mass_kg for s in scene.sizes]),
        "fps": np.array(scene.fps),
        "seed": np.array(scene.seed),
        "image_size": np.array(rig[0].size),
        "visibility_tolerance_m": np.array(VISIBILITY_TOLERANCE_M),
        "visibility_own_part_radii": np.array(OWN_PART_RADII),
    }
    if scene.n_animals > 1:
        arrays |= {
            "points2d_all": points2d,
            "visible_all": visible,
            "points3d_all": scene.points3d,
            "actions_all": scene.actions,
        }
    with atomic_write(path) as handle:  # a file object: np.savez adds no ".npz"
        np.savez_compressed(handle, **arrays)


def export_scene(
    scene: Scene,
    rig: Rig,
    out: pathlib.Path,
    *,
    pixel_format: PixelFormat,
    overlay: bool = False,
    progress: Callable[[int], None] | None = None,
) -> ExportSummary:
    """Render every frame of every camera into ``out`` (which must be prepared).

    ``progress(1)`` is called after each image (frames x cameras in all), for a progress
    bar; the summary lists what was written.
    """
    _check_folder_names(rig)
    started = time.perf_counter()
    rig.save(out / CALIBRATION_NAME)
    points2d, visible = scene_ground_truth(scene, rig)
    save_ground_truth(out / GROUND_TRUTH_NAME, scene, rig, points2d, visible)
    renderer = StudioRenderer(
        rig, scene.enclosure, pixel_format=pixel_format, noise_seed=scene.seed, cache_cameras=1
    )
    for v, camera in enumerate(rig):  # camera after camera: one view's caches in memory
        folder = out / camera.name
        folder.mkdir(exist_ok=True)
        if overlay:
            (out / OVERLAY_FOLDER / camera.name).mkdir(parents=True, exist_ok=True)
        for f in range(scene.n_frames):
            image = renderer.render(scene, v, f)
            name = f"{f:06d}.png"
            _write_png(
                folder / name, cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
            )
            if overlay:
                bgr = draw_overlay(
                    to_bgr(image, renderer.pixel_format), points2d[f, v], visible[f, v]
                )
                _write_png(out / OVERLAY_FOLDER / camera.name / name, bgr)
            if progress is not None:
                progress(1)
        logger.info("rendered %s: %d frames", camera.name, scene.n_frames)
    names = rig.names
    frames = f"{names[0]}/" if len(names) == 1 else f"{names[0]}/ .. {names[-1]}/"
    written = (CALIBRATION_NAME, GROUND_TRUTH_NAME, f"{frames} (PNG frames)")
    if overlay:
        written += (f"{OVERLAY_FOLDER}/",)
    return ExportSummary(scene.n_frames, len(rig), time.perf_counter() - started, written)
