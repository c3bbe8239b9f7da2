"""Pictures: offscreen rendering (or its fallback) and the laser ray hook."""

from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.render import draw_matplotlib, laser_hit, render_png


@pytest.fixture(scope="module")
def plant():
    return TestbedPlant("diamond_70A", sensor_noise_mm=0.0)


def test_laser_ray_hits_the_tissue_in_front_of_the_tip(plant):
    plant.reset()
    hit = laser_hit(plant.model, plant.data) * 1e3
    tip = plant.true_measurement()[:3]
    face_x = plant.tissue_home_mm[0] - 0.5 * plant.design.tissue.size_mm[0]
    assert hit[0] == pytest.approx(face_x, abs=1e-6)
    axis = plant.tip_rotation()[:, 0]
    # The hit lies on the fibre axis.
    along = np.dot(hit - tip, axis)
    np.testing.assert_allclose(hit, tip + along * axis, atol=1e-6)
    assert 19.0 < along < 30.0


def test_render_png_writes_an_image(plant, tmp_path):
    path = render_png(plant, tmp_path / "scene.png", width=320, height=240)
    image = plt.imread(path)
    assert image.shape[:2] == (240, 320) or image.shape[0] > 100  # fallback figures have their own size
    assert image[..., :3].std() > 0.01  # not a blank image
    method = json.loads((tmp_path / "scene.json").read_text())["method"]
    assert method.startswith("mujoco") or method == "matplotlib fallback"


def test_matplotlib_fallback_drawing(plant):
    fig, axes = draw_matplotlib(plant.model, plant.data)
    assert len(axes) == 2 and len(axes[0].lines) >= 3
    plt.close(fig)
