"""The renderer's appearance knobs and fixed animal sizes (training-data randomisation)."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.studio import Appearance, StudioRenderer, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.geometry.studio_rig import studio_rig


def _render(appearance: Appearance | None):
    rig = scaled_rig(studio_rig(8), 8)
    scene = simulate_scene(2, seed=0)
    renderer = StudioRenderer(rig, pixel_format="RGB8", noise_sigma_dn=0, appearance=appearance)
    return renderer.render(scene, 2, 0), renderer.animal_mask(scene, 2, 0) >= 0


def test_fur_and_wall_colours_and_light_change_what_is_rendered():
    standard, body = _render(None)
    assert body.any()
    grey_fur, _ = _render(Appearance(fur_rgb=(90.0, 90.0, 90.0)))
    fur = grey_fur[body].astype(int)
    assert np.all(fur[:, 0] == fur[:, 1]) and not np.array_equal(grey_fur[body], standard[body])
    assert np.array_equal(grey_fur[~body], standard[~body])  # the background is untouched
    red_walls, _ = _render(Appearance(wall_rgb=(200.0, 20.0, 20.0)))
    changed = np.any(red_walls != standard, axis=-1)
    assert changed[~body].mean() > 0.2 and not changed[body].any()
    dim, _ = _render(Appearance(ambient=0.1, diffuse=0.2, light_direction=(0.0, 0.0, -1.0)))
    assert dim[body].mean() < 0.5 * standard[body].mean()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"fur_rgb": (300.0, 0.0, 0.0)},
            r"fur_rgb must be three values within 0\.\.255, got \(300\.0, 0\.0, 0\.0\)",
        ),
        (
            {"wall_rgb": (1.0, 2.0)},
            r"wall_rgb must be three values within 0\.\.255, got \(1\.0, 2\.0\)",
        ),
        (
            {"light_direction": (0.0, 0.0, 0.0)},
            r"light_direction must be a non-zero 3-vector, got \(0\.0, 0\.0, 0\.0\)",
        ),
        ({"ambient": -0.1}, r"ambient must be within 0\.\.2, got -0\.1"),
    ],
)
def test_bad_appearances_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        Appearance(**kwargs)


def test_fixed_masses_set_the_animal_sizes():
    scene = simulate_scene(3, n_animals=2, seed=4, masses_kg=(5.5, 12.0))
    assert [s.mass_kg for s in scene.sizes] == [5.5, 12.0]
    with pytest.raises(
        ValueError, match=r"^masses_kg must give one mass per animal \(1\), got \(6\.0, 7\.0\)$"
    ):
        simulate_scene(3, seed=4, masses_kg=(6.0, 7.0))
    with pytest.raises(
        ValueError, match=r"^macaque mass must be within 5\.5\.\.12\.0 kg, got 20\.0$"
    ):
        simulate_scene(3, seed=4, masses_kg=(20.0,))
