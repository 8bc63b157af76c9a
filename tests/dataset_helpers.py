"""The simulated studio as the dataset pipeline's ground truth: small, quick, rendered."""

from __future__ import annotations

import functools

import numpy as np

from acquisition.studio import StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.dataset.annotations import Annotations
from inference.dataset.proposals import proposed_view_truth
from inference.geometry import studio_rig


class RenderedFrames:
    """A FrameReader over the simulated studio (frames rendered on demand, cached)."""

    def __init__(self, scene, rig) -> None:
        self.scene, self.rig = scene, rig
        self.renderer = StudioRenderer(rig, noise_seed=1)
        self.frame = functools.lru_cache(maxsize=4096)(self._frame)

    def _frame(self, camera: str, index: int) -> np.ndarray:
        return self.renderer.render(self.scene, self.rig.index_of(camera), int(index))

    def background(self, camera: str) -> np.ndarray:
        return self.renderer.view(self.rig.index_of(camera)).background

    def stack(self, camera: str) -> np.ndarray:
        return np.stack([self.frame(camera, f) for f in range(self.scene.n_frames)])


@functools.cache
def small_studio(n_frames: int = 60, n_animals: int = 1, seed: int = 3):
    """(scene, rig of 8 cameras at quarter resolution, frames)."""
    scene = simulate_scene(n_frames, n_animals=n_animals, seed=seed)
    rig = scaled_rig(studio_rig(8), 4)
    return scene, rig, RenderedFrames(scene, rig)


def simulated_annotations(scene, rig, keys, rng, *, sigma_px=2.5, n_views=4):
    """The visible ground-truth landmarks of the proposed views, with Gaussian noise;
    returns (annotations, clean points)."""
    gt2d, visible = scene_ground_truth(scene, rig)
    frames, cams, clean = proposed_view_truth(
        scene.points3d[:, 0], gt2d[:, :, 0], visible[:, :, 0], rig, keys, n_views
    )
    noisy = clean + rng.normal(0.0, sigma_px, clean.shape)
    return Annotations(np.array(frames), tuple(cams), noisy), clean
