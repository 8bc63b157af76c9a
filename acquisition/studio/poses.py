"""Pose templates: bone directions of each action in the animal's own frame.

A body frame is three world unit vectors: ``forward`` (where the head points along the
trunk), ``left`` and ``dorsal`` (out of the back). A template gives, per MACAQUE edge,
the bone direction as (forward, left, dorsal) components; limbs swing with the gait
phase. Directions are normalised by :func:`acquisition.studio.body.forward_kinematics`.
"""

from __future__ import annotations

import enum

import numpy as np

from inference.geometry.skeleton import MACAQUE


class Action(enum.IntEnum):
    """Ground-truth behaviour label of one frame (stored as its int value)."""

    WALK = 0  # quadrupedal walking on the floor
    STAND = 1  # bipedal standing
    SIT = 2  # sitting on the floor or on a barrel
    CLIMB = 3  # climbing a wall, belly to the wall
    CLIMB_SUPINE = 4  # upside down under the ceiling, belly up
    JUMP = 5  # airborne between perches (barrels) or down to the floor


ACTION_NAMES = tuple(a.name.lower() for a in Action)

# Templates below list one direction per edge in MACAQUE.edges order: neck>head,
# head>nose, neck>r_shoulder, r_shoulder>r_hand, neck>l_shoulder, l_shoulder>l_hand,
# neck>hip, hip>r_knee, r_knee>r_foot, hip>l_knee, l_knee>l_foot, hip>tail.
HEAD_EDGES = (MACAQUE.edge_index("neck", "head"), MACAQUE.edge_index("head", "nose"))
# (edge, phase offset in cycles) of the four limbs that swing with the gait.
_ARM_EDGES = (
    (MACAQUE.edge_index("right_shoulder", "right_hand"), 0.0),
    (MACAQUE.edge_index("left_shoulder", "left_hand"), 0.5),
)
_LEG_EDGES = (
    (MACAQUE.edge_index("hip", "right_knee"), 0.25),
    (MACAQUE.edge_index("hip", "left_knee"), 0.75),
)

# Rest directions (forward, left, dorsal) per edge; right side has negative left.
_TEMPLATES: dict[Action, list[tuple[float, float, float]]] = {
    Action.WALK: [
        (0.6, 0.0, 0.45), (1.0, 0.0, -0.25),
        (0.1, -1.0, -0.4), (0.0, -0.08, -1.0), (0.1, 1.0, -0.4), (0.0, 0.08, -1.0),
        (-1.0, 0.0, -0.06),
        (0.35, -0.25, -1.0), (-0.35, 0.0, -1.0), (0.35, 0.25, -1.0), (-0.35, 0.0, -1.0),
        (-1.0, 0.0, 0.5),
    ],
    Action.STAND: [
        (0.25, 0.0, 1.0), (1.0, 0.0, -0.1),
        (0.0, -1.0, -0.2), (0.25, -0.15, -1.0), (0.0, 1.0, -0.2), (0.25, 0.15, -1.0),
        (-0.2, 0.0, -1.0),
        (0.35, -0.25, -1.0), (-0.15, -0.05, -1.0), (0.35, 0.25, -1.0), (-0.15, 0.05, -1.0),
        (-1.0, 0.0, -0.6),
    ],
    Action.SIT: [
        (0.3, 0.0, 1.0), (1.0, 0.0, -0.2),
        (0.0, -1.0, -0.2), (0.6, -0.2, -1.0), (0.0, 1.0, -0.2), (0.6, 0.2, -1.0),
        (-0.25, 0.0, -1.0),
        (0.8, -0.4, 0.9), (0.3, -0.1, -1.0), (0.8, 0.4, 0.9), (0.3, 0.1, -1.0),
        (-1.0, 0.0, -0.15),
    ],
    Action.CLIMB: [
        (0.6, 0.0, 0.5), (0.8, 0.0, 0.6),
        (0.1, -1.0, -0.3), (0.8, -0.5, -0.25), (0.1, 1.0, -0.3), (0.8, 0.5, -0.25),
        (-1.0, 0.0, -0.05),
        (0.6, -0.8, -0.25), (-0.7, -0.2, -0.4), (0.6, 0.8, -0.25), (-0.7, 0.2, -0.4),
        (-1.0, 0.0, 0.3),
    ],
    Action.CLIMB_SUPINE: [
        (0.7, 0.0, 0.4), (0.9, 0.0, 0.3),
        (0.1, -1.0, -0.3), (0.0, -0.3, -1.0), (0.1, 1.0, -0.3), (0.0, 0.3, -1.0),
        (-1.0, 0.0, 0.1),
        (0.3, -0.5, -1.0), (-0.2, 0.0, -1.0), (0.3, 0.5, -1.0), (-0.2, 0.0, -1.0),
        (-1.0, 0.0, 0.8),
    ],
    Action.JUMP: [
        (0.8, 0.0, 0.4), (1.0, 0.0, 0.0),
        (0.1, -1.0, -0.3), (1.0, -0.2, -0.4), (0.1, 1.0, -0.3), (1.0, 0.2, -0.4),
        (-1.0, 0.0, -0.1),
        (-0.6, -0.3, -0.6), (-1.0, 0.0, -0.3), (-0.6, 0.3, -0.6), (-1.0, 0.0, -0.3),
        (-1.0, 0.0, 0.3),
    ],
}  # fmt: skip
TEMPLATES = {action: np.array(rows) for action, rows in _TEMPLATES.items()}

# Fore-aft swing amplitude (forward component) of arms and legs per action.
_SWING = {Action.WALK: 0.45, Action.CLIMB: 0.35, Action.CLIMB_SUPINE: 0.4}
HEAD_SWAY_RAD = 0.5  # head turning while standing or sitting
HEAD_SWAY_PERIOD_S = 3.0


def local_directions(action: Action, phase: np.ndarray, sway: np.ndarray) -> np.ndarray:
    """(n, 12, 3) bone directions in the body frame.

    ``phase`` (n,) is the gait phase in cycles (limbs swing fore-aft with it); ``sway``
    (n,) the head's turn about the dorsal axis in radians.
    """
    phase = np.asarray(phase, dtype=np.float64)
    dirs = np.repeat(TEMPLATES[action][None], phase.shape[0], axis=0)
    amplitude = _SWING.get(action, 0.0)
    if amplitude:
        for edge, offset in (*_ARM_EDGES, *_LEG_EDGES):
            dirs[:, edge, 0] += amplitude * np.sin(2.0 * np.pi * (phase + offset))
    cos_s, sin_s = np.cos(sway)[:, None], np.sin(sway)[:, None]
    head = dirs[:, HEAD_EDGES, :].copy()
    dirs[:, HEAD_EDGES, 0] = cos_s * head[..., 0] - sin_s * head[..., 1]
    dirs[:, HEAD_EDGES, 1] = sin_s * head[..., 0] + cos_s * head[..., 1]
    return dirs


def body_frame(forward: np.ndarray, dorsal: np.ndarray) -> np.ndarray:
    """(3, 3) rows forward, left, dorsal from two orthogonal world unit vectors."""
    forward = np.asarray(forward, dtype=np.float64)
    dorsal = np.asarray(dorsal, dtype=np.float64)
    forward = forward - dorsal * (forward @ dorsal)
    forward /= np.linalg.norm(forward)
    return np.stack([forward, np.cross(dorsal, forward), dorsal])


def world_directions(local: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(n, 12, 3) body-frame directions and a (3, 3) frame (rows f, l, d) -> world."""
    return local @ frame
