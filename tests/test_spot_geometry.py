"""The spot as a smooth model output: ray/plane intersection, its Jacobian, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.spot import SpotMissError, TissueSurface, spot_on_surface
from ssmpc.testbed.tissue import quat_to_matrix, rotvec_to_quat

SURFACE = TissueSurface(point_mm=(-1.0, 0.0, 0.0), half_extent_mm=(30.0, 30.0))


def _pose(seed: int = 0):
    rng = np.random.default_rng(seed)
    position = np.array([120.0, 0.5, -30.0]) + rng.normal(0, 1.0, 3)
    rotation = quat_to_matrix(rotvec_to_quat(rng.normal(0, 0.05, 3)))
    tip = np.array([98.0, 0.2, -31.0]) + rng.normal(0, 1.0, 3)
    direction = np.array([1.0, 0.0, -0.3]) + rng.normal(0, 0.05, 3)
    return tip, tip - direction / np.linalg.norm(direction), position, rotation


@pytest.mark.parametrize("seed", range(5))
def test_spot_lies_on_the_face_along_the_ray(seed):
    tip, tip2, position, rotation = _pose(seed)
    uv, _, _ = spot_on_surface(tip, tip2, position, rotation, SURFACE)
    world = position + rotation @ (np.array(SURFACE.point_mm) + np.array(SURFACE.axes).T @ uv)
    ray = world - tip
    direction = (tip - tip2) / np.linalg.norm(tip - tip2)
    np.testing.assert_allclose(np.cross(ray, direction), 0.0, atol=1e-9)  # on the ray
    assert ray @ direction > 0  # in front of the tip


@pytest.mark.parametrize("seed", range(5))
def test_jacobian_matches_finite_differences(seed):
    tip, tip2, position, rotation = _pose(seed)
    _, Ja, Jb = spot_on_surface(tip, tip2, position, rotation, SURFACE)
    h = 1e-6
    for J, which in ((Ja, 0), (Jb, 1)):
        numeric = np.empty((2, 3))
        for j in range(3):
            step = np.zeros(3)
            step[j] = h
            points = [np.array(tip), np.array(tip2)]
            plus, minus = [p.copy() for p in points], [p.copy() for p in points]
            plus[which] += step
            minus[which] -= step
            numeric[:, j] = (
                spot_on_surface(*plus, position, rotation, SURFACE)[0]
                - spot_on_surface(*minus, position, rotation, SURFACE)[0]
            ) / (2 * h)
        np.testing.assert_allclose(J, numeric, rtol=1e-6, atol=1e-7)


def test_jacobian_matches_casadi():
    import casadi

    tip, tip2, position, rotation = _pose(3)
    a, b = casadi.SX.sym("a", 3), casadi.SX.sym("b", 3)
    n = rotation @ np.array(SURFACE.normal)
    c = position + rotation @ np.array(SURFACE.point_mm)
    e = a - b
    s = casadi.dot(casadi.DM(n), casadi.DM(c) - a) / casadi.dot(casadi.DM(n), e)
    w = a + s * e
    uv = casadi.DM(np.array(SURFACE.axes) @ rotation.T) @ (w - casadi.DM(c))
    jac = casadi.Function("spot_jacobian", [a, b], [casadi.jacobian(uv, a), casadi.jacobian(uv, b)])
    Ja_ref, Jb_ref = (np.array(m) for m in jac(tip, tip2))
    _, Ja, Jb = spot_on_surface(tip, tip2, position, rotation, SURFACE)
    np.testing.assert_allclose(Ja, Ja_ref, atol=1e-10)
    np.testing.assert_allclose(Jb, Jb_ref, atol=1e-10)


def test_bad_input_gives_clear_errors():
    tip, tip2, position, rotation = _pose(0)
    with pytest.raises(ValueError, match="tissue_position_mm"):
        spot_on_surface(tip, tip2, np.full(3, np.nan), rotation, SURFACE)
    with pytest.raises(ValueError, match="tissue_rotation"):
        spot_on_surface(tip, tip2, position, np.full((3, 3), np.nan), SURFACE)
    with pytest.raises(SpotMissError, match="misses"):  # pointing away from the face
        spot_on_surface(tip2, tip, position, rotation, SURFACE)
    with pytest.raises(SpotMissError, match="off the tissue face"):  # the ray misses the face sideways
        spot_on_surface(tip, tip2, position + np.array([0.0, 100.0, 0.0]), rotation, SURFACE)
    with pytest.raises(SpotMissError, match="tumour_point_tissue_mm"):  # a tumour point off the tissue
        SURFACE.uv([-1.0, 45.0, 0.0])
    with pytest.raises(SpotMissError, match="off the plane"):
        SURFACE.uv([3.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="normal"):
        TissueSurface(normal=(2.0, 0.0, 0.0))
    assert isinstance(SpotMissError("x"), ValueError)


def test_surface_of_a_design_matches_the_testbed_ray():
    """The analytic spot agrees with MuJoCo's ray cast on the testbed's tissue box."""
    from ssmpc.testbed import TestbedPlant
    from ssmpc.testbed.laser import laser_spot
    from ssmpc.testbed.tissue import StewartPlatform, TissueDriver, TumourMotion

    plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0)
    plant.reset(seed=0)
    driver = TissueDriver(plant.model, plant.data, TumourMotion(seed=1), StewartPlatform())
    surface = TissueSurface.from_design(plant.design)
    for t in (0.0, 1.3, 2.1):
        driver.update(t)
        cast = laser_spot(plant.model, plant.data)
        z = plant.true_measurement()
        position, quaternion = driver.tissue_pose(t)
        uv, _, _ = spot_on_surface(z[:3], z[3:], position, quat_to_matrix(quaternion), surface)
        np.testing.assert_allclose(uv, np.array(surface.axes) @ cast.tissue_mm, atol=1e-6)


def test_batch_spot_matches_the_single_one_and_marks_misses():
    from ssmpc.spot.geometry import spot_uv_batch

    poses = [_pose(seed) for seed in range(4)]
    tips, tip2s, positions, rotations = (np.array(column) for column in zip(*poses, strict=True))
    tip2s[3] = 2 * tips[3] - tip2s[3]  # the last ray points away from the face
    uv = spot_uv_batch(tips, tip2s, positions, rotations, SURFACE)
    for i in range(3):
        np.testing.assert_allclose(uv[i], spot_on_surface(*poses[i], SURFACE)[0], atol=1e-10)
    assert np.all(np.isnan(uv[3]))
