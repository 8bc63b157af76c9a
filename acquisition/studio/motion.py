"""Motion of one synthetic macaque: behaviour bouts planned as segments, posed by FK.

The planner strings together *bouts* (wander on the floor, climb a wall and perhaps
cross the ceiling upside down, jump between barrels, or, beside another animal,
approach / follow / cross it). A bout is a chain of segments, each one action over a
straight path on a support surface (floor, barrel top, wall, ceiling) or a ballistic
arc; the actions follow the physical order of :data:`ALLOWED_TRANSITIONS` (climbing
starts only from standing at a wall, supine climbing only from climbing to the
ceiling, jumps land sitting on a barrel or standing on the floor). Each segment poses
the body from bone directions (templates of :mod:`acquisition.studio.poses`, limbs
swinging with a distance-driven gait phase) by forward kinematics, and rests the
contact landmarks (hands, feet, hip when sitting) on its support. The first
``BLEND_S`` seconds of a segment blend root and bone directions from where the last one
ended; those transition frames carry the new segment's label. Everything is
vectorised over the frames of a segment and deterministic for a given generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from acquisition.studio.body import CAPSULE_NAMES, BodySize, forward_kinematics
from acquisition.studio.enclosure import Enclosure, Support, Wall, walls_of
from acquisition.studio.poses import Action, body_frame, local_directions, world_directions
from inference.geometry.skeleton import MACAQUE

FPS = 30.0
BLEND_S = 0.5
WALK_SPEED_M_S = (0.5, 1.5)
CLIMB_SPEED_M_S = (0.3, 0.6)
SUPINE_SPEED_M_S = (0.25, 0.5)
STRIDE_M = 0.5  # gait cycle length on the floor (reference animal); half that when climbing
GRAVITY_M_S2 = 9.81
JUMP_CLEARANCE_M = 0.25  # apex of a jump above its higher end
WALL_STAND_OFF_M = 0.3  # where an animal stands to reach up a wall
INSIDE_MARGIN_M = 0.01  # landmarks keep this far inside the enclosure

ALLOWED_TRANSITIONS: dict[Action, frozenset[Action]] = {
    Action.WALK: frozenset({Action.STAND, Action.SIT, Action.JUMP}),
    Action.STAND: frozenset({Action.WALK, Action.SIT, Action.CLIMB}),
    Action.SIT: frozenset({Action.WALK, Action.STAND, Action.JUMP}),
    Action.CLIMB: frozenset({Action.CLIMB_SUPINE, Action.STAND}),
    Action.CLIMB_SUPINE: frozenset({Action.CLIMB}),
    Action.JUMP: frozenset({Action.SIT, Action.STAND}),
}

# Landmarks resting on the support per action, and the capsule whose radius lifts them.
_CONTACT_NAMES: dict[Action, tuple[tuple[str, str], ...]] = {
    Action.WALK: (
        ("right_hand", "right_arm"), ("left_hand", "left_arm"),
        ("right_foot", "right_shin"), ("left_foot", "left_shin"),
    ),
    Action.STAND: (("right_foot", "right_shin"), ("left_foot", "left_shin")),
    Action.SIT: (("hip", "trunk"), ("right_foot", "right_shin"), ("left_foot", "left_shin")),
    Action.CLIMB: (
        ("right_hand", "right_arm"), ("left_hand", "left_arm"),
        ("right_foot", "right_shin"), ("left_foot", "left_shin"),
    ),
    Action.CLIMB_SUPINE: (
        ("right_hand", "right_arm"), ("left_hand", "left_arm"),
        ("right_foot", "right_shin"), ("left_foot", "left_shin"),
    ),
}  # fmt: skip
# The same as (landmark index, capsule index) pairs.
_CONTACTS: dict[Action, tuple[tuple[int, int], ...]] = {
    action: tuple(
        (MACAQUE.index(landmark), CAPSULE_NAMES.index(capsule)) for landmark, capsule in pairs
    )
    for action, pairs in _CONTACT_NAMES.items()
}


@dataclass(frozen=True)
class Motion:
    """One animal's motion: landmarks (F, 13, 3) metres and action labels (F,) int8."""

    points3d: np.ndarray
    actions: np.ndarray
    size: BodySize
    fps: float


class _Planner:
    """Builds segments one after the other from the animal's current state."""

    def __init__(
        self,
        rng: np.random.Generator,
        size: BodySize,
        enclosure: Enclosure,
        other_necks: np.ndarray | None,
        fps: float,
    ) -> None:
        self.rng, self.size, self.enclosure, self.fps = rng, size, enclosure, fps
        self.other = other_necks
        self.walls = walls_of(enclosure)
        self.lengths = size.bone_lengths_m
        self.radii = size.capsule_radii_m
        self.floor = Support(np.array([0.0, 0.0, 1.0]), 0.0)
        self.ceiling = Support(np.array([0.0, 0.0, -1.0]), -enclosure.height_m)
        self.last_local = np.zeros(
            (len(MACAQUE.edges), 3)
        )  # the last frame's pose in its body frame
        self.last_frame = np.eye(3)
        self.roots: list[np.ndarray] = []
        self.dirs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.n_frames = 0
        self.gait_phase = 0.0
        self.sway_phase = float(rng.uniform(0.0, 1.0))
        self.heading = self._unit(rng.normal(size=2))
        self.neck = np.array([*self._clear_floor_point(0.4), 0.5])

    # -- helpers ------------------------------------------------------------------------

    @staticmethod
    def _unit(v: np.ndarray) -> np.ndarray:
        norm = float(np.linalg.norm(v))
        return v / norm if norm > 1e-9 else np.array([1.0, 0.0])

    def _frames_for(self, duration_s: float) -> int:
        return max(1, round(duration_s * self.fps))

    def _moving_frames(self, duration_s: float) -> int:
        """Frames of a moving segment: never shorter than the blend, so blends complete."""
        return max(self._frames_for(duration_s), self._frames_for(BLEND_S) + 1)

    def _clear_floor_point(self, margin_m: float) -> np.ndarray:
        h = self.enclosure.half_width_m - margin_m
        for _ in range(200):
            xy = self.rng.uniform(-h, h, size=2)
            if self.enclosure.floor_clear(xy, margin_m):
                return xy
        raise ValueError(
            f"no free floor {margin_m} m clear of walls and barrels: the barrels fill the enclosure"
        )

    def _place(
        self, action: Action, anchor: np.ndarray, dirs: np.ndarray, support: Support
    ) -> np.ndarray:
        """Neck positions (n, 3) resting the action's contact landmarks on ``support``."""
        pts = forward_kinematics(np.zeros(3), dirs, self.lengths)
        contacts = _CONTACTS[action]
        heights = np.stack(
            [self.radii[c] - pts[:, j] @ support.normal for j, c in contacts], axis=-1
        )
        along_plane = anchor - np.outer(anchor @ support.normal - support.offset, support.normal)
        return along_plane + np.outer(heights.max(axis=-1), support.normal)

    def _emit(
        self,
        action: Action,
        anchor: np.ndarray,
        frame: np.ndarray,
        phase: np.ndarray,
        support: Support | None,
    ) -> None:
        n = anchor.shape[0]
        t = (self.n_frames + np.arange(n)) / self.fps
        sway = np.zeros(n)
        if action in (Action.STAND, Action.SIT):
            sway = 0.5 * np.sin(2 * np.pi * (t / 3.0 + self.sway_phase))
        local = local_directions(action, phase, sway)
        frames = np.broadcast_to(frame, (n, 3, 3))
        root = anchor
        if support is not None:
            root = self._place(action, anchor, world_directions(local, frame), support)
        if self.roots:
            blend = min(self._frames_for(BLEND_S), n)
            w = np.ones(n)
            s = (np.arange(blend) + 1.0) / (blend + 1.0)
            w[:blend] = s * s * (3.0 - 2.0 * s)  # smoothstep
            # Pose in the body frame by normalised lerp, the body frame itself by slerp:
            # blending world directions instead would fold the trunk in a U-turn.
            local = (1.0 - w)[:, None, None] * self.last_local + w[:, None, None] * local
            local /= np.linalg.norm(local, axis=-1, keepdims=True)
            turn = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([self.last_frame.T, frame.T])))
            frames = np.transpose(turn(w).as_matrix(), (0, 2, 1))
            if support is not None:  # a jump's arc already starts at the last root
                root = (1.0 - w)[:, None] * self.roots[-1][-1] + w[:, None] * root
        self.last_local, self.last_frame = local[-1], frame
        self.roots.append(root)
        self.dirs.append(np.einsum("nkc,ncx->nkx", local, frames))
        self.actions.append(np.full(n, int(action), dtype=np.int8))
        self.n_frames += n
        self.neck = root[-1]

    def _advance_gait(self, distance_m: np.ndarray, stride_m: float) -> np.ndarray:
        phase = self.gait_phase + distance_m / (stride_m * self.size.scale)
        self.gait_phase = float(phase[-1])
        return phase

    # -- segments -----------------------------------------------------------------------

    def walk_to(self, goal_xy: np.ndarray) -> None:
        start = self.neck[:2].copy()
        distance = float(np.linalg.norm(goal_xy - start))
        speed = self.rng.uniform(*WALK_SPEED_M_S)
        n = self._moving_frames(distance / speed)
        s = (np.arange(n) + 1.0) / n
        xy = start + np.outer(s, goal_xy - start)
        if distance > 1e-6:
            self.heading = self._unit(goal_xy - start)
        anchor = np.column_stack([xy, np.zeros(n)])
        frame = body_frame(np.array([*self.heading, 0.0]), np.array([0.0, 0.0, 1.0]))
        self._emit(
            Action.WALK, anchor, frame, self._advance_gait(s * distance, STRIDE_M), self.floor
        )

    def stay(
        self,
        action: Action,
        duration_s: float,
        support: Support,
        xy: np.ndarray | None = None,
        heading: np.ndarray | None = None,
    ) -> None:
        """Stand or sit still (the head turns) on a floor-like support."""
        if heading is not None:
            self.heading = self._unit(heading)
        n = self._frames_for(duration_s)
        anchor = np.repeat(np.array([*(self.neck[:2] if xy is None else xy), 0.0])[None], n, axis=0)
        frame = body_frame(np.array([*self.heading, 0.0]), np.array([0.0, 0.0, 1.0]))
        self._emit(action, anchor, frame, np.full(n, self.gait_phase), support)

    def climb_to(self, wall: Wall, along_m: float, z_m: float) -> None:
        along0 = float(
            np.clip((self.neck[:2] - wall.corner) @ wall.along, 0.3, wall.length_m - 0.3)
        )
        z0 = float(np.clip(self.neck[2], 0.3, self.enclosure.height_m - 0.3))
        span = np.array([along_m - along0, z_m - z0])
        distance = float(np.linalg.norm(span))
        n = self._moving_frames(distance / self.rng.uniform(*CLIMB_SPEED_M_S))
        s = (np.arange(n) + 1.0) / n
        anchor = wall.point(along0 + s * span[0], z0 + s * span[1])
        normal = np.array([*wall.normal, 0.0])
        frame = body_frame(np.array([0.0, 0.0, 1.0]), normal)
        phase = self._advance_gait(s * distance, STRIDE_M / 2)
        self._emit(Action.CLIMB, anchor, frame, phase, wall.support())

    def supine_to(self, goal_xy: np.ndarray) -> None:
        start = self.neck[:2].copy()
        distance = float(np.linalg.norm(goal_xy - start))
        n = self._moving_frames(distance / self.rng.uniform(*SUPINE_SPEED_M_S))
        s = (np.arange(n) + 1.0) / n
        self.heading = self._unit(goal_xy - start)
        anchor = np.column_stack(
            [start + np.outer(s, goal_xy - start), np.full(n, self.enclosure.height_m)]
        )
        frame = body_frame(np.array([*self.heading, 0.0]), np.array([0.0, 0.0, -1.0]))
        phase = self._advance_gait(s * distance, STRIDE_M / 2)
        self._emit(Action.CLIMB_SUPINE, anchor, frame, phase, self.ceiling)

    def jump_to(self, landing: Action, xy: np.ndarray, support: Support, duration_s: float) -> None:
        """A ballistic jump, then ``landing`` (SIT or STAND) for ``duration_s`` at ``xy``."""
        heading = self._unit(xy - self.neck[:2])
        frame = body_frame(np.array([*heading, 0.0]), np.array([0.0, 0.0, 1.0]))
        first = world_directions(local_directions(landing, np.zeros(1), np.zeros(1)), frame)
        end = self._place(landing, np.array([[*xy, 0.0]]), first, support)[0]
        start = self.neck
        apex = max(start[2], end[2]) + JUMP_CLEARANCE_M
        vz = np.sqrt(2 * GRAVITY_M_S2 * (apex - start[2]))
        flight_s = (vz + np.sqrt(vz * vz + 2 * GRAVITY_M_S2 * (start[2] - end[2]))) / GRAVITY_M_S2
        n = max(4, round(flight_s * self.fps))
        t = (np.arange(n) + 1.0) / n * flight_s
        arc = start + np.outer(t / flight_s, end - start)
        arc[:, 2] = start[2] + vz * t - 0.5 * GRAVITY_M_S2 * t * t
        arc[-1] = end
        self.heading = heading
        self._emit(Action.JUMP, arc, frame, np.full(n, self.gait_phase), None)
        self.stay(landing, duration_s, support, xy=xy)

    # -- bouts --------------------------------------------------------------------------

    def wander(self) -> None:
        for _ in range(int(self.rng.integers(1, 4))):
            self._walk_clear(self._clear_floor_point(0.3))
        action = Action.SIT if self.rng.random() < 0.5 else Action.STAND
        self.stay(action, self.rng.uniform(1.0, 3.0), self.floor)

    def _walk_clear(self, goal: np.ndarray) -> None:
        """Walk to ``goal``, by way of a detour point when a barrel is in the way."""
        clear = self.enclosure.segment_clear
        if not clear(self.neck[:2], goal, 0.12):
            for _ in range(50):
                via = self._clear_floor_point(0.3)
                if clear(self.neck[:2], via, 0.12) and clear(via, goal, 0.12):
                    self.walk_to(via)
                    break
        self.walk_to(goal)

    def climb(self) -> None:
        wall = self.walls[int(self.rng.integers(4))]
        for _ in range(30):
            along = float(self.rng.uniform(0.4, wall.length_m - 0.4))
            foot = wall.point(along, 0.0)[:2] + WALL_STAND_OFF_M * wall.normal
            if self.enclosure.floor_clear(foot, 0.1):
                break
        self._walk_clear(foot)
        self.stay(Action.STAND, self.rng.uniform(0.6, 1.5), self.floor, heading=-wall.normal)
        top = self.enclosure.height_m - 0.3
        self.climb_to(wall, along + self.rng.uniform(-0.4, 0.4), self.rng.uniform(1.2, 1.9))
        if self.rng.random() < 0.6:
            self.climb_to(wall, along, top)
            goal_wall = self.walls[int(self.rng.integers(4))]
            goal_along = float(self.rng.uniform(0.4, wall.length_m - 0.4))
            goal = goal_wall.point(goal_along, 0.0)[:2] + WALL_STAND_OFF_M * goal_wall.normal
            self.supine_to(goal)
            wall, along = goal_wall, goal_along
        self.climb_to(wall, along, 0.8 * self.size.scale)
        foot = wall.point(along, 0.0)[:2] + WALL_STAND_OFF_M * wall.normal
        self.stay(
            Action.STAND, self.rng.uniform(0.5, 1.0), self.floor, xy=foot, heading=-wall.normal
        )

    def perch(self) -> None:
        barrels = self.enclosure.barrels
        if not barrels:
            self.wander()
            return
        i = int(self.rng.integers(len(barrels)))
        b = barrels[i]
        centre = np.array([b.x_m, b.y_m])
        away = self._unit(self.neck[:2] - centre)
        for _ in range(12):
            beside = centre + away * (b.radius_m + 0.35)
            if self.enclosure.floor_clear(beside, 0.12):
                break
            angle = self.rng.uniform(-np.pi, np.pi)
            away = np.array([np.cos(angle), np.sin(angle)])
        self._walk_clear(beside)
        top = Support(np.array([0.0, 0.0, 1.0]), b.height_m)
        self.jump_to(Action.SIT, centre, top, self.rng.uniform(1.5, 3.5))
        others = [
            j
            for j, o in enumerate(barrels)
            if j != i and np.hypot(o.x_m - b.x_m, o.y_m - b.y_m) < 1.8
        ]
        if others and self.rng.random() < 0.6:
            b = barrels[others[int(self.rng.integers(len(others)))]]
            centre = np.array([b.x_m, b.y_m])
            top = Support(np.array([0.0, 0.0, 1.0]), b.height_m)
            self.jump_to(Action.SIT, centre, top, self.rng.uniform(1.0, 3.0))
        for _ in range(30):
            angle = self.rng.uniform(-np.pi, np.pi)
            down = centre + np.array([np.cos(angle), np.sin(angle)]) * (b.radius_m + 0.5)
            if self.enclosure.floor_clear(down, 0.3):
                break
        self.jump_to(Action.STAND, down, self.floor, self.rng.uniform(0.4, 1.0))

    def social(self) -> None:
        """Approach, follow or cross the other animal (by its track in ``other``)."""
        if self.other is None:
            raise ValueError("a social bout needs the other animal's track, got none")
        mode = self.rng.integers(3)
        for _ in range(3 if mode == 1 else 1):
            t = min(self.n_frames + int(self.fps * 1.5), self.other.shape[0] - 1)
            target = self.other[t, :2]
            if mode == 0:  # approach: stop a body length short of it
                goal = target + 0.35 * self._unit(self.neck[:2] - target)
            elif mode == 1:  # follow: walk to where it was a second earlier
                goal = self.other[max(t - int(self.fps), 0), :2]
            else:  # cross its path: through where it was two seconds ago, and beyond
                passed = self.other[max(t - int(2 * self.fps), 0), :2]
                goal = passed + 0.8 * self._unit(passed - self.neck[:2])
            h = self.enclosure.half_width_m - 0.3
            goal = np.clip(goal, -h, h)
            if not self.enclosure.floor_clear(goal, 0.25):
                goal = self._clear_floor_point(0.3)
            self._walk_clear(goal)
        self.stay(
            Action.STAND if self.rng.random() < 0.5 else Action.SIT,
            self.rng.uniform(0.5, 1.5),
            self.floor,
        )


def generate_motion(
    n_frames: int,
    rng: np.random.Generator,
    size: BodySize,
    enclosure: Enclosure,
    *,
    other_necks: np.ndarray | None = None,
    fps: float = FPS,
) -> Motion:
    """``n_frames`` frames of one animal's motion; ``other_necks`` (F', 3) makes it social."""
    if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1:
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    planner = _Planner(rng, size, enclosure, other_necks, fps)
    bouts = [planner.wander, planner.climb, planner.perch]
    weights = [0.4, 0.35, 0.25]
    if other_necks is not None:
        bouts.append(planner.social)
        weights = [0.2, 0.2, 0.15, 0.45]
    planner.wander()
    while planner.n_frames < n_frames:
        bouts[int(rng.choice(len(bouts), p=weights))]()
    roots = np.concatenate(planner.roots)[:n_frames]
    dirs = np.concatenate(planner.dirs)[:n_frames]
    points = forward_kinematics(roots, dirs, planner.lengths)
    return Motion(
        keep_inside(points, enclosure), np.concatenate(planner.actions)[:n_frames], size, fps
    )


def keep_inside(points: np.ndarray, enclosure: Enclosure) -> np.ndarray:
    """Translate each pose (F, J, 3) the least that puts every landmark inside the enclosure."""
    lo = enclosure.lower + INSIDE_MARGIN_M
    hi = enclosure.upper - INSIDE_MARGIN_M
    shift = np.maximum(lo - points.min(axis=-2), 0.0) - np.maximum(points.max(axis=-2) - hi, 0.0)
    return points + shift[..., None, :]
