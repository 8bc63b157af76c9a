"""The simulated studio: synthetic macaques, their motion, and a renderer of the 62 views.

``simulate_scene`` makes the motion (13 landmarks per animal, action labels per frame),
``StudioRenderer`` / ``RenderedFrameSource`` the images, ``scene_ground_truth`` the 2D
landmarks and visibility per view.
"""

from acquisition.studio.frame_source import RenderedFrameSource
from acquisition.studio.ground_truth import landmark_visibility, scene_ground_truth
from acquisition.studio.poses import ACTION_NAMES, Action
from acquisition.studio.render import Appearance, StudioRenderer
from acquisition.studio.scene import Scene, simulate_scene

__all__ = [
    "ACTION_NAMES",
    "Action",
    "Appearance",
    "RenderedFrameSource",
    "Scene",
    "StudioRenderer",
    "landmark_visibility",
    "scene_ground_truth",
    "simulate_scene",
]
