"""Synthetic calibration scenes for the calibration tests: small rigs, board views, view folders."""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

import cv2
import numpy as np

from inference.calibration import ObservationSet, parse_board
from inference.calibration.synthetic import (
    camera_from_world,
    project_board,
    render_board,
    studio_board_poses,
)
from inference.geometry import Camera, Rig, studio_rig

STUDIO_BOARD = "charuco:7x10:0.06:0.045:DICT_5X5_100"
DETECTION_NOISE_PX = 0.3


def scaled(camera: Camera, factor: float) -> Camera:
    """``camera`` with its image scaled by ``factor`` (a smaller sensor behind the same lens)."""
    k = camera.matrix.copy()
    k[:2] *= factor
    size = (round(camera.size[0] * factor), round(camera.size[1] * factor))
    return Camera(camera.name, size, k, camera.distortion, camera.rvec, camera.tvec, camera.fisheye)


def small_rig(n_cameras: int = 6, *, fisheye: bool = False, factor: float = 1.0) -> Rig:
    return Rig(scaled(c, factor) for c in studio_rig(n_cameras, fisheye=fisheye))


def projected_observations(
    cameras: Sequence[Camera],
    board_spec: str,
    n_poses: int,
    seed: int,
    *,
    noise_px: float = DETECTION_NOISE_PX,
    poses=None,
) -> tuple[ObservationSet, list]:
    """(observations, board-to-world poses) of a board carried through the studio."""
    board = parse_board(board_spec)
    rng = np.random.default_rng(seed)
    if poses is None:
        poses = studio_board_poses(Rig(cameras), board, n_poses, rng)
    detections = {
        c.name: {
            f"{k:04d}": project_board(c, board, camera_from_world(c, p), noise_px=noise_px, rng=rng)
            for k, p in enumerate(poses)
        }
        for c in cameras
    }
    return ObservationSet.from_mapping([c.name for c in cameras], detections), poses


def write_view_folder(
    folder: pathlib.Path, cameras: Sequence[Camera], board_spec: str, poses, seed: int
) -> None:
    """Render every camera's image of every board pose into folder/<camera>/<view>.png
    (views a camera cannot see are left out, as a lab would delete empty frames)."""
    board = parse_board(board_spec)
    rng = np.random.default_rng(seed)
    for c in cameras:
        (folder / c.name).mkdir(parents=True, exist_ok=True)
        for k, pose in enumerate(poses):
            local = camera_from_world(c, pose)
            if project_board(c, board, local) is None:
                continue
            cv2.imwrite(
                str(folder / c.name / f"{k:04d}.png"),
                render_board(c, board, local, rng=rng, supersample=2),
            )


def floor_pose(board_spec: str) -> tuple[np.ndarray, np.ndarray]:
    """Board-to-world pose of the board lying face up on the floor, its origin at the world origin."""
    board = parse_board(board_spec)
    del board
    return np.diag([1.0, -1.0, -1.0]), np.zeros(3)


def write_rig_file(
    path: pathlib.Path, names: Sequence[str], calibration: str | None = None
) -> pathlib.Path:
    lines = []
    if calibration is not None:
        lines.append(f'calibration = "{calibration}"')
    lines += [
        '[trigger]\ndevice = "sim"\nhost = "local1"\n',
        '[storage]\nvolume = "/tmp/oms-ring"\n',
        '[endpoints]\ncontrol = "tcp://127.0.0.1:5550"\ntelemetry = "tcp://127.0.0.1:5551"\npose_stream = "tcp://127.0.0.1:5552"\n',
        '[[host]]\nname = "local1"\naddress = "127.0.0.1"\n',
    ]
    for i, n in enumerate(names):
        lines.append(
            f'[[camera]]\nname = "{n}"\nserial = "S{i:04d}"\nhost = "local1"\nbackend = "sim"\n'
        )
    path.write_text("\n".join(lines))
    return path
