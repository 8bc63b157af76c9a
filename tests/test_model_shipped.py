"""The demo model shipped in the repo: it keeps the contract and finds the simulated animal."""

from __future__ import annotations

import numpy as np

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio import StudioRenderer, scene_ground_truth, simulate_scene
from acquisition.studio.render import scaled_rig
from inference.geometry.skeleton import MACAQUE
from inference.geometry.studio_rig import studio_rig
from inference.model import DEMO_MODEL_PATH, PoseModel
from inference.model.evaluate import BODY_AXIS


def test_the_shipped_demo_model_keeps_the_contract_and_its_budget():
    model = PoseModel.load(DEMO_MODEL_PATH)
    assert model.input_size == 128 and model.contract.map_size == 16
    assert DEMO_MODEL_PATH.stat().st_size <= 10_000_000
    assert float(model.contract.metadata["gflop_per_crop"]) <= 1.0
    assert (DEMO_MODEL_PATH.parent / "MODEL_CARD.md").is_file()


def test_the_shipped_demo_model_finds_the_body_axis_of_an_unseen_animal():
    model = PoseModel.load(DEMO_MODEL_PATH)
    rig = scaled_rig(studio_rig(8), 2)
    scene = simulate_scene(1, seed=4242, masses_kg=(9.0,))  # a seed no training set used
    truth2d, visible = scene_ground_truth(scene, rig)
    renderer = StudioRenderer(rig, pixel_format=PixelFormat.MONO8)
    axis = [MACAQUE.index(n) for n in BODY_AXIS]
    errors = []
    for v in range(len(rig)):
        gt, seen = truth2d[0, v, 0], visible[0, v, 0]
        if seen.sum() < 8:
            continue
        box = model.box_around(gt)
        points = model.predict(renderer.render(scene, v, 0), PixelFormat.MONO8, [box]).points[0]
        diagonal = np.hypot(*np.ptp(gt, axis=0))
        errors += list(np.linalg.norm(points - gt, axis=-1)[axis][seen[axis]] / diagonal)
    assert len(errors) >= 10
    assert np.median(errors) < 0.1  # untrained (4 steps): ~0.7
