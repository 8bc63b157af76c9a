"""Training crops from the simulated studio, randomised so a model does not learn one look.

Crops are drawn in groups. Each group has its own look (fur shade, wall colour, key
light, ambient and diffuse shading, sensor noise: :class:`acquisition.studio.Appearance`),
its own 8 cameras drawn from the 62 of the studio rig, and a few scenes of one or two
animals whose masses come from ``mass_range_kg``. Per view and animal the crop is the
square around its projected landmarks, scaled and shifted at random (the animal's size
in the crop varies, and it is not always centred). Held-out data
(:mod:`inference.model.evaluate`) uses other seeds, other masses and the standard look.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from acquisition.studio import Appearance, StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.enclosure import Enclosure, WallFinish
from acquisition.studio.render import scaled_rig
from inference.geometry.rig import Rig
from inference.geometry.studio_rig import studio_rig
from inference.model.crops import box_around, crop_image
from inference.model.training_set import CropBatch

MIN_VISIBLE_LANDMARKS = 5
MIN_BOX_DIAGONAL_PX = 24.0  # at the rendering scale; smaller animals are not worth a crop


@dataclass(frozen=True)
class StudioCropSpec:
    """How many crops to draw, and from what."""

    crop_size: int = 128
    n_groups: int = 40
    scenes_per_group: int = 3
    frames_per_scene: int = 12
    scene_frames: int = 300
    cameras_per_group: int = 8
    downscale: int = 2
    mass_range_kg: tuple[float, float] = (6.0, 11.0)
    two_animal_fraction: float = 0.25
    scale_range: tuple[float, float] = (1.15, 1.6)
    max_shift: float = 0.08
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("crop_size", "n_groups", "scenes_per_group", "frames_per_scene"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.frames_per_scene > self.scene_frames:
            raise ValueError(
                f"frames_per_scene ({self.frames_per_scene}) exceeds scene_frames ({self.scene_frames})"
            )


def random_appearance(rng: np.random.Generator) -> tuple[Appearance, WallFinish, float]:
    """A random look: (appearance, wall finish, sensor noise sigma in DN)."""
    shade = rng.uniform(0.45, 1.5)  # dark to pale fur, hue from grey-brown to ginger
    fur = np.clip(np.array([150.0, 118.0, 88.0]) * shade * rng.uniform(0.85, 1.15, 3), 10, 245)
    finish = WallFinish.GREEN if rng.random() < 0.2 else WallFinish.BEIGE
    wall = None if rng.random() < 0.3 else tuple(float(v) for v in rng.uniform(40, 235, 3))
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(35), np.radians(90))
    light = (
        float(np.cos(elevation) * np.cos(azimuth)),
        float(np.cos(elevation) * np.sin(azimuth)),
        float(np.sin(elevation)),
    )
    ambient = float(rng.uniform(0.25, 0.6))
    look = Appearance(
        fur_rgb=tuple(float(v) for v in fur),
        wall_rgb=wall,
        light_direction=light,
        ambient=ambient,
        diffuse=float(rng.uniform(0.4, 0.9)),
    )
    return look, finish, float(rng.uniform(0.5, 6.0))


def studio_crop_batches(spec: StudioCropSpec) -> Iterator[CropBatch]:
    """One :class:`CropBatch` per group of ``spec`` (deterministic in ``spec.seed``)."""
    full_rig = studio_rig()
    for group in range(spec.n_groups):
        rng = np.random.default_rng([spec.seed, group, 0x0C0D])
        look, finish, noise = random_appearance(rng)
        enclosure = Enclosure(finish=finish)
        cameras = rng.choice(len(full_rig), spec.cameras_per_group, replace=False)
        rig = scaled_rig(Rig(full_rig[int(c)] for c in cameras), spec.downscale)
        renderer = StudioRenderer(
            rig,
            enclosure,
            pixel_format="RGB8",
            noise_seed=int(rng.integers(2**31)),
            noise_sigma_dn=noise,
            appearance=look,
        )
        images, points, visible = [], [], []
        for k in range(spec.scenes_per_group):
            n_animals = 2 if rng.random() < spec.two_animal_fraction else 1
            masses = tuple(float(m) for m in rng.uniform(*spec.mass_range_kg, n_animals))
            scene = simulate_scene(
                spec.scene_frames,
                n_animals=n_animals,
                seed=int(spec.seed * 100_000 + group * 10 + k),
                enclosure=enclosure,
                masses_kg=masses,
            )
            frames = np.sort(rng.choice(scene.n_frames, spec.frames_per_scene, replace=False))
            scene = dataclasses.replace(
                scene, points3d=scene.points3d[frames], actions=scene.actions[frames]
            )
            points2d, seen = scene_ground_truth(scene, rig)
            for f in range(scene.n_frames):
                for v in range(len(rig)):
                    image = None
                    for a in range(n_animals):
                        crop = _crop_of(spec, rng, rig[v].size, points2d[f, v, a], seen[f, v, a])
                        if crop is None:
                            continue
                        box, crop_points, crop_visible = crop
                        if image is None:
                            image = renderer.render(scene, v, f)
                        images.append(crop_image(image, box, spec.crop_size))
                        points.append(crop_points)
                        visible.append(crop_visible)
        if images:
            yield CropBatch(
                np.stack(images),
                np.stack(points).astype(np.float32),
                np.stack(visible),
            )


def _crop_of(
    spec: StudioCropSpec,
    rng: np.random.Generator,
    size: tuple[int, int],
    points: np.ndarray,
    seen: np.ndarray,
):
    """(box, crop points (13, 2), visible (13,)) for one animal in one view, or None."""
    if seen.sum() < MIN_VISIBLE_LANDMARKS:
        return None
    finite = points[np.all(np.isfinite(points), axis=-1)]
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    centre = (lo + hi) / 2
    if np.hypot(*(hi - lo)) < MIN_BOX_DIAGONAL_PX or not (
        0 <= centre[0] < size[0] and 0 <= centre[1] < size[1]
    ):
        return None
    scale = rng.uniform(*spec.scale_range)
    shift = tuple(rng.uniform(-spec.max_shift, spec.max_shift, 2))
    box = box_around(points, scale, shift)
    crop_points = box.to_crop(points, spec.crop_size)
    inside = np.all((crop_points >= -0.5) & (crop_points < spec.crop_size - 0.5), axis=-1)
    return box, np.nan_to_num(crop_points, nan=-1.0), seen & inside
