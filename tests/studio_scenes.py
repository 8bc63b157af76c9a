"""Hand-built scenes for the simulated-studio tests: static poses placed where a test wants them."""

from __future__ import annotations

import numpy as np

from acquisition.studio.body import BodySize, forward_kinematics
from acquisition.studio.enclosure import Enclosure
from acquisition.studio.poses import Action, body_frame, local_directions, world_directions
from acquisition.studio.scene import Scene
from inference.geometry.camera import Camera
from inference.geometry.rig import Rig

SIZE = BodySize(8.0)
SMALL_IMAGE = (320, 256)


def standing_pose(neck: np.ndarray, heading: tuple[float, float] = (1.0, 0.0)) -> np.ndarray:
    """(13, 3) a bipedal standing pose with its neck at ``neck``."""
    frame = body_frame(np.array([*heading, 0.0]), np.array([0.0, 0.0, 1.0]))
    dirs = world_directions(local_directions(Action.STAND, np.zeros(1), np.zeros(1)), frame)[0]
    return forward_kinematics(np.asarray(neck, dtype=np.float64), dirs, SIZE.bone_lengths_m)


def static_scene(poses: list[np.ndarray], enclosure: Enclosure | None = None) -> Scene:
    """A one-frame scene of the given (13, 3) poses, all standing, all 8 kg."""
    points = np.stack(poses)[None]
    return Scene(
        points3d=points,
        actions=np.full((1, len(poses)), int(Action.STAND), dtype=np.int8),
        sizes=(SIZE,) * len(poses),
        enclosure=Enclosure(barrels=()) if enclosure is None else enclosure,
        fps=30.0,
        seed=0,
    )


def looking_at(name: str, position: tuple[float, float, float], target: np.ndarray) -> Camera:
    """A small undistorted pinhole camera at ``position`` aimed at ``target``."""
    width, height = SMALL_IMAGE
    matrix = np.array(
        [[200.0, 0.0, width / 2 - 0.5], [0.0, 200.0, height / 2 - 0.5], [0.0, 0.0, 1.0]]
    )
    return Camera.look_at(
        name, np.array(position), target, size=SMALL_IMAGE, matrix=matrix, distortion=np.zeros(4)
    )


def two_view_rig(target: np.ndarray) -> Rig:
    """cam_a on the west wall and cam_b on the gate wall, both aimed at ``target``."""
    return Rig(
        [
            looking_at("cam_a", (-1.2, 0.0, 1.0), target),
            looking_at("cam_b", (0.0, -1.2, 1.0), target),
        ]
    )
