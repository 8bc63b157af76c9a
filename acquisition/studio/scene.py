"""A scene: one or two synthetic macaques moving through the enclosure over time."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from acquisition.studio.body import CAPSULE_ENDS, N_CAPSULES, BodySize
from acquisition.studio.enclosure import Enclosure
from acquisition.studio.motion import FPS, generate_motion, keep_inside
from acquisition.studio.poses import ACTION_NAMES
from inference.geometry.skeleton import MACAQUE

MAX_ANIMALS = 2
MIN_BODY_GAP_M = 0.2  # trunk to trunk (two trunk radii and a little air)
_BODY_SAMPLES = 6
_NUDGE_SMOOTHING_FRAMES = 3.0


@dataclass(frozen=True)
class Capsules:
    """The body surfaces of every animal at one instant.

    ``a``, ``b`` (..., K, 3) capsule axis ends and ``radius`` (K,) metres; ``owner`` (K,)
    the animal index of each capsule.
    """

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    owner: np.ndarray


@dataclass(frozen=True)
class Scene:
    """``points3d`` (F, A, 13, 3) metres, ``actions`` (F, A) int8 (``ACTION_NAMES``)."""

    points3d: np.ndarray
    actions: np.ndarray
    sizes: tuple[BodySize, ...]
    enclosure: Enclosure
    fps: float
    seed: int

    @property
    def n_frames(self) -> int:
        return int(self.points3d.shape[0])

    @property
    def n_animals(self) -> int:
        return int(self.points3d.shape[1])

    @property
    def action_names(self) -> tuple[str, ...]:
        return ACTION_NAMES

    def check_frame(self, frame: int) -> int:
        if (
            isinstance(frame, bool)
            or not isinstance(frame, int | np.integer)
            or not 0 <= frame < self.n_frames
        ):
            raise ValueError(
                f"scene frame must be an integer within 0..{self.n_frames - 1}, got {frame!r}"
            )
        return int(frame)

    def capsules(self, frame: int) -> Capsules:
        """Every animal's capsules at ``frame``, animal after animal."""
        return self.capsules_of(self.points3d[self.check_frame(frame)])

    def capsules_of(self, points: np.ndarray) -> Capsules:
        """Capsules of poses (..., A, 13, 3): ends (..., A*13, 3), animal after animal."""
        lead = points.shape[:-3]
        a = points[..., CAPSULE_ENDS[:, 0], :].reshape(*lead, -1, 3)
        b = points[..., CAPSULE_ENDS[:, 1], :].reshape(*lead, -1, 3)
        radius = np.concatenate([s.capsule_radii_m for s in self.sizes])
        owner = np.repeat(np.arange(self.n_animals), N_CAPSULES)
        return Capsules(a, b, radius, owner)


def simulate_scene(
    n_frames: int,
    *,
    n_animals: int = 1,
    seed: int = 0,
    enclosure: Enclosure | None = None,
    fps: float = FPS,
    masses_kg: Sequence[float] | None = None,
) -> Scene:
    """A deterministic scene of ``n_frames`` frames at ``fps``.

    Each animal draws its size and motion from its own child of ``seed``; the second
    animal plans its walks around the first one's track (approach, follow, cross) and
    is nudged aside where the two bodies would merge (:func:`keep_apart`).
    ``masses_kg`` (one per animal) fixes the animals' sizes instead (held-out data of a
    pose model differs in size from its training data); the motion stays the seed's.
    """
    if isinstance(n_animals, bool) or n_animals not in range(1, MAX_ANIMALS + 1):
        raise ValueError(f"n_animals must be 1 or 2, got {n_animals!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if masses_kg is not None and len(masses_kg) != n_animals:
        raise ValueError(
            f"masses_kg must give one mass per animal ({n_animals}), got {masses_kg!r}"
        )
    enclosure = Enclosure() if enclosure is None else enclosure
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n_animals)]
    motions = []
    for i, rng in enumerate(rngs):
        size = BodySize.random(rng)  # drawn even when fixed, so the motion stays the seed's
        if masses_kg is not None:
            size = BodySize(float(masses_kg[i]))
        other = motions[0].points3d[:, MACAQUE.root] if i > 0 else None
        motions.append(generate_motion(n_frames, rng, size, enclosure, other_necks=other, fps=fps))
    points = [m.points3d for m in motions]
    if n_animals == 2:
        points[1] = keep_apart(points[1], points[0], enclosure)
    return Scene(
        points3d=np.stack(points, axis=1),
        actions=np.stack([m.actions for m in motions], axis=1),
        sizes=tuple(m.size for m in motions),
        enclosure=enclosure,
        fps=fps,
        seed=int(seed),
    )


def body_gap(first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of two animals' trunks and heads, poses (F, J, 3) each.

    Returns (distance (F,) between the nearest of their ``_BODY_SAMPLES`` points, and
    the floor-plane offset (F, 2) from the first animal's nearest point to the second's).
    """
    p = _body_points(first)
    q = _body_points(second)
    offsets = q[:, None, :, :] - p[:, :, None, :]  # (F, S, S, 3)
    distance = np.linalg.norm(offsets, axis=-1).reshape(len(p), -1)
    nearest = np.argmin(distance, axis=-1)
    offset = offsets.reshape(len(p), -1, 3)[np.arange(len(p)), nearest, :2]
    return distance[np.arange(len(p)), nearest], offset


def _body_points(points: np.ndarray) -> np.ndarray:
    """(F, S, 3) points along the trunk (neck to hip) and the head."""
    neck, hip, head = (points[:, j] for j in MACAQUE.indices("neck", "hip", "head"))
    s = np.linspace(0.0, 1.0, _BODY_SAMPLES - 1)[None, :, None]
    return np.concatenate([neck[:, None] + s * (hip - neck)[:, None], head[:, None]], axis=1)


def keep_apart(mover: np.ndarray, other: np.ndarray, enclosure: Enclosure) -> np.ndarray:
    """Translate ``mover``'s poses (F, J, 3) across the floor wherever its body comes
    within ``MIN_BODY_GAP_M`` of ``other``'s, smoothly over time, so the two do not merge.

    A rigid shift per frame leaves bone lengths unchanged; the shift is smoothed over a
    few frames so that it adds no jerk.
    """
    from scipy.ndimage import gaussian_filter1d

    moved = mover
    for _ in range(12):  # smoothing weakens the push: repeat until it holds
        gap, offset = body_gap(other, moved)
        if gap.min() >= MIN_BODY_GAP_M:
            break
        necks = moved[:, MACAQUE.root, :2] - other[:, MACAQUE.root, :2]
        offset = np.where(np.linalg.norm(offset, axis=-1, keepdims=True) > 1e-6, offset, necks)
        norm = np.linalg.norm(offset, axis=-1, keepdims=True)
        direction = np.where(norm > 1e-9, offset / np.maximum(norm, 1e-9), [1.0, 0.0])
        push = np.clip(MIN_BODY_GAP_M - gap, 0.0, None)[:, None] * direction
        push = gaussian_filter1d(push * 2.0, _NUDGE_SMOOTHING_FRAMES, axis=0, mode="nearest")
        shift = np.concatenate([push, np.zeros((push.shape[0], 1))], axis=-1)
        moved = keep_inside(moved + shift[:, None], enclosure)
    return moved
