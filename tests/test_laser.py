"""The laser spot (mj_ray along the fibre axis onto the tissue) and the tip reference of the spot task."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ssmpc.testbed.laser import LaserSpot, laser_spot, spot_error_mm
from ssmpc.testbed.spot_task import tip_reference, tip_reference_from_driver
from ssmpc.testbed.tissue import (
    StewartPlatform,
    TissueDriver,
    TumourMotion,
    TumourMotionConfig,
    quat_to_matrix,
    rotvec_to_quat,
)

# fibre tip at the origin looking along +x; tissue: a 2 mm thick box whose front face is at x = 20 mm
SCENE = """
<mujoco>
  <worldbody>
    <body name="fibre" mocap="true">
      <geom name="cap" type="sphere" size="0.003" group="3"/>
      <site name="fibre_tip"/>
    </body>
    <body name="fog" pos="0.01 0 0"><geom type="box" size="0.001 0.02 0.02" group="0"/></body>
    <body name="tissue" mocap="true" pos="0.021 0 0">
      <geom type="box" size="0.001 0.03 0.03" group="3"/>
    </body>
    <body name="shield" mocap="true" pos="0 0.2 0">
      <geom type="box" size="0.001 0.005 0.005" group="3"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def scene() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return model, data


def mocap(model: mujoco.MjModel, name: str) -> int:
    return int(model.body(name).mocapid[0])


def aim(model: mujoco.MjModel, data: mujoco.MjData, rotvec: list[float], tip_mm=(0.0, 0.0, 0.0)) -> None:
    data.mocap_pos[mocap(model, "fibre")] = np.asarray(tip_mm) / 1e3
    data.mocap_quat[mocap(model, "fibre")] = rotvec_to_quat(np.asarray(rotvec, dtype=float))
    mujoco.mj_kinematics(model, data)


def test_straight_fibre_hits_the_front_face(scene) -> None:
    model, data = scene
    spot = laser_spot(model, data)
    assert spot.hit
    np.testing.assert_allclose(spot.world_mm, [20.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(spot.tissue_mm, [-1.0, 0.0, 0.0], atol=1e-9)
    assert spot.distance_mm == pytest.approx(20.0, abs=1e-9)  # the group-0 "fog" and the own cap are ignored
    assert spot_error_mm(spot, [-1.0, 3.0, 4.0]) == pytest.approx(5.0, abs=1e-9)


def test_own_body_is_excluded_by_default(scene) -> None:
    model, data = scene
    assert laser_spot(model, data, bodyexclude=-1).hit is False  # the fibre's own cap blocks the beam
    cap = laser_spot(model, data, tissue_body="fibre", bodyexclude=-1)
    assert cap.hit and cap.distance_mm == pytest.approx(3.0, abs=1e-9)  # leaves the 3 mm cap sphere


@pytest.mark.parametrize(("yaw_deg", "pitch_deg"), [(10.0, 0.0), (0.0, 15.0), (-20.0, 5.0)])
def test_tilted_fibre(scene, yaw_deg: float, pitch_deg: float) -> None:
    model, data = scene
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    # first pitch about y (x -> -z), then yaw about world z
    quat = mujoco_quat_product(rotvec_to_quat([0.0, 0.0, yaw]), rotvec_to_quat([0.0, pitch, 0.0]))
    data.mocap_quat[mocap(model, "fibre")] = quat
    mujoco.mj_kinematics(model, data)
    direction = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
    spot = laser_spot(model, data)
    distance = 20.0 / direction[0]
    np.testing.assert_allclose(spot.world_mm, distance * direction, atol=1e-9)
    assert spot.distance_mm == pytest.approx(distance, abs=1e-9)
    np.testing.assert_allclose(spot.tissue_mm, spot.world_mm - [21.0, 0.0, 0.0], atol=1e-9)


def mujoco_quat_product(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, q1, q2)
    return out


def test_moved_and_rotated_tissue(scene) -> None:
    model, data = scene
    tissue = mocap(model, "tissue")
    data.mocap_pos[tissue] = [0.031, 0.005, -0.002]
    mujoco.mj_kinematics(model, data)
    spot = laser_spot(model, data)
    np.testing.assert_allclose(spot.world_mm, [30.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(spot.tissue_mm, [-1.0, -5.0, 2.0], atol=1e-9)
    # rotate the tissue 30 deg about z: the front face (local x = -1 mm) is now oblique
    angle = math.radians(30.0)
    data.mocap_quat[tissue] = rotvec_to_quat([0.0, 0.0, angle])
    mujoco.mj_kinematics(model, data)
    spot = laser_spot(model, data)
    normal = quat_to_matrix(rotvec_to_quat([0.0, 0.0, angle]))[:, 0]
    centre = np.array([31.0, 5.0, -2.0])
    distance = (centre - normal) @ normal / normal[0]  # ray x e_x meets the plane (p - c + n) . n = 0
    np.testing.assert_allclose(spot.world_mm, [distance, 0.0, 0.0], atol=1e-9)
    assert spot.tissue_mm[0] == pytest.approx(-1.0, abs=1e-9)
    rotation = quat_to_matrix(rotvec_to_quat([0.0, 0.0, angle]))
    np.testing.assert_allclose(rotation @ spot.tissue_mm + centre, spot.world_mm, atol=1e-9)


def test_miss_reports_no_hit(scene) -> None:
    model, data = scene
    aim(model, data, [0.0, 0.0, math.radians(80.0)])  # far beside the 60 mm wide tissue
    spot = laser_spot(model, data)
    assert spot.hit is False
    assert (
        np.all(np.isnan(spot.world_mm)) and np.all(np.isnan(spot.tissue_mm)) and math.isnan(spot.distance_mm)
    )
    assert math.isnan(spot_error_mm(spot, [0.0, 0.0, 0.0]))
    aim(model, data, [0.0, 0.0, math.pi])  # backwards
    assert laser_spot(model, data).hit is False


def test_another_group3_body_in_the_way_blocks_the_beam(scene) -> None:
    model, data = scene
    data.mocap_pos[mocap(model, "shield")] = [0.01, 0.0, 0.0]
    mujoco.mj_kinematics(model, data)
    assert laser_spot(model, data).hit is False
    spot = laser_spot(model, data, tissue_body="shield")
    assert spot.hit and spot.distance_mm == pytest.approx(9.0, abs=1e-9)


def test_moved_mocap_needs_mj_kinematics_before_the_ray(scene) -> None:
    model, data = scene
    data.mocap_pos[mocap(model, "tissue")] = [0.041, 0.0, 0.0]
    stale = laser_spot(model, data)
    assert stale.distance_mm == pytest.approx(20.0, abs=1e-9)  # geom poses not yet recomputed
    mujoco.mj_kinematics(model, data)
    fresh = laser_spot(model, data)
    assert fresh.distance_mm == pytest.approx(40.0, abs=1e-9)


def test_tissue_driver_update_is_seen_by_the_ray(scene) -> None:
    model, data = scene
    motion = TumourMotion(TumourMotionConfig(rotation_excursion_deg=(0.0, 0.0, 0.0)), seed=1)
    driver = TissueDriver(model, data, motion, StewartPlatform())
    for t in (0.5, 2.0, 3.1):
        driver.update(t)
        displacement, _ = motion.pose(t)
        spot = laser_spot(model, data)
        assert spot.distance_mm == pytest.approx(20.0 + displacement[0], abs=1e-9)
        np.testing.assert_allclose(spot.tissue_mm, [-1.0, -displacement[1], -displacement[2]], atol=1e-9)
        expected = math.hypot(displacement[1], displacement[2])
        assert spot_error_mm(spot, driver.tumour_point_mm) == pytest.approx(expected, abs=1e-9)
        assert expected > 0.05


def test_validation_of_names_and_shapes(scene) -> None:
    model, data = scene
    with pytest.raises(ValueError, match="`site` must name a site of the model; received 'laser'"):
        laser_spot(model, data, site="laser")
    with pytest.raises(ValueError, match="`tissue_body` must name a body of the model; received 'liver'"):
        laser_spot(model, data, tissue_body="liver")
    with pytest.raises(ValueError, match=r"`tumour_point_tissue_mm` must have shape \(3,\); received \(2,\)"):
        spot_error_mm(laser_spot(model, data), [1.0, 2.0])
    with pytest.raises(ValueError, match=r"`world_mm` must have shape \(3,\)"):
        LaserSpot(True, np.zeros(2), np.zeros(3), 1.0)
    assert laser_spot(model, data).to_dict()["distance_mm"] == pytest.approx(20.0)


# --------------------------------------------------------------------------- spot task
def follow(model, data, driver, reference, quat=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    errors = []
    for k, t in enumerate(reference.time):
        driver.update(t)
        aim(model, data, [0.0, 0.0, 0.0], tip_mm=reference.tip[k])
        data.mocap_quat[mocap(model, "fibre")] = quat
        mujoco.mj_kinematics(model, data)
        errors.append(spot_error_mm(laser_spot(model, data), driver.tumour_point_mm))
    return np.array(errors)


def test_tip_reference_puts_the_spot_on_the_tumour(scene) -> None:
    model, data = scene
    translation_only = TumourMotionConfig(rotation_excursion_deg=(0.0, 0.0, 0.0))
    driver = TissueDriver(model, data, TumourMotion(translation_only, seed=2), StewartPlatform())
    time = np.arange(0.0, 8.0, 0.1)
    reference = tip_reference_from_driver(driver, time)
    assert reference.measurement_names == ("tip_x", "tip_y", "tip_z")
    np.testing.assert_allclose(reference.tip[:, 0], 0.0, atol=1e-12)  # tip x held at its rest value
    np.testing.assert_allclose(reference.tip[:, 1:], driver.tumour_point_world(time)[:, 1:], atol=1e-12)
    assert np.ptp(reference.tip[:, 2]) > 3.0
    assert np.max(follow(model, data, driver, reference)) < 1e-9  # exact while the fibre stays along +x
    # the approximation: a fibre tilted by 2 deg misses by about distance * tan(2 deg)
    tilted = follow(model, data, driver, reference, quat=rotvec_to_quat([0.0, 0.0, math.radians(2.0)]))
    assert np.mean(tilted) == pytest.approx(20.0 * math.tan(math.radians(2.0)), rel=0.15)
    # tissue rotations do not matter for a tumour point on the surface
    rotating = TissueDriver(model, data, TumourMotion(seed=2), StewartPlatform())
    assert rotating.motion.config.rotation_excursion_deg != (0.0, 0.0, 0.0)
    errors = follow(model, data, rotating, tip_reference_from_driver(rotating, time, tip_rest_mm=(0, 0, 0)))
    assert np.max(errors) < 1e-9


def test_tip_reference_options_and_refusals() -> None:
    motion = TumourMotion(seed=0)
    platform = StewartPlatform()
    time = np.linspace(0.0, 4.0, 41)
    args = dict(tumour_point_tissue_mm=(-1.0, 0.0, 0.0), tissue_position_mm=(21.0, 0.0, 0.0))
    reference = tip_reference(motion, platform, time, (0.5, 1.0, 2.0), with_tip2=True, **args)
    assert reference.n_channels == 6
    np.testing.assert_allclose(reference.channels(["tip2_x"])[:, 0], -0.5, atol=1e-12)
    np.testing.assert_allclose(reference.channels(["tip2_y", "tip2_z"]), reference.tip[:, 1:], atol=1e-12)
    assert reference.metadata["kind"] == "tip_reference" and reference.metadata["seed"] == 0
    assert reference.units["tip_y"] == "mm"
    big = TumourMotion(TumourMotionConfig(respiration_excursion_mm=(0.0, 0.0, 40.0)), seed=0)
    with pytest.raises(ValueError, match=r"leg \d would be .* mm at time index \d+ \(t = .* s\)"):
        tip_reference(big, platform, time, (0.0, 0.0, 0.0), **args)
    with pytest.raises(ValueError, match="`tip_rest_mm` must be 3 finite numbers"):
        tip_reference(motion, platform, time, (0.0, 0.0), **args)


def test_reference_along_a_tilted_fibre_axis(scene) -> None:
    model, data = scene
    translation_only = TumourMotionConfig(rotation_excursion_deg=(0.0, 0.0, 0.0))
    driver = TissueDriver(model, data, TumourMotion(translation_only, seed=6), StewartPlatform())
    tilt = rotvec_to_quat([0.0, math.radians(12.0), math.radians(-5.0)])
    axis = quat_to_matrix(tilt)[:, 0]
    time = np.arange(0.0, 6.0, 0.2)
    straight = tip_reference_from_driver(driver, time)
    assert np.mean(follow(model, data, driver, straight, quat=tilt)) > 1.0  # +x assumption is off by ~13 deg
    reference = tip_reference_from_driver(driver, time, fibre_axis=axis, with_tip2=True)
    np.testing.assert_allclose(reference.tip[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(
        reference.tip - reference.channels(["tip2_x", "tip2_y", "tip2_z"]), [axis] * 30
    )
    assert np.max(follow(model, data, driver, reference, quat=tilt)) < 1e-9
    with pytest.raises(ValueError, match="`fibre_axis` must point along \\+x"):
        tip_reference_from_driver(driver, time, fibre_axis=(-1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="`fibre_axis` must be 3 numbers or 'rest'; received 'down'"):
        tip_reference_from_driver(driver, time, fibre_axis="down")


# --------------------------------------------------------------------------- with the testbed plant
def test_tissue_and_laser_on_the_testbed_plant() -> None:
    from ssmpc.testbed import TestbedPlant

    plant = TestbedPlant("diamond_70A", seed=0, sensor_noise_mm=0.0)
    plant.reset()
    model, data = plant.model, plant.data
    site, body = model.site("fibre_tip").id, model.body("tissue").id
    tip = data.site_xpos[site] * 1e3
    axis = data.site_xmat[site].reshape(3, 3)[:, 0]
    # the tip pitches down under gravity at rest; centre the tissue on the rest fibre axis
    mocap = model.body_mocapid[body]
    front = (data.mocap_pos[mocap][0] - model.geom_size[model.body_geomadr[body]][0]) * 1e3
    data.mocap_pos[mocap][1:] = (tip[1:] + (front - tip[0]) / axis[0] * axis[1:]) / 1e3
    mujoco.mj_kinematics(model, data)
    motion = TumourMotion(TumourMotionConfig(rotation_excursion_deg=(0.0, 0.0, 0.0)), seed=0)
    driver = TissueDriver(model, data, motion, StewartPlatform())
    np.testing.assert_allclose(driver.tumour_point_mm, [-1.0, 0.0, 0.0], atol=1e-6)
    rest_spot = laser_spot(model, data).world_mm
    for _ in range(40):  # 1 s at the tension floor: the tip stays at rest while the tissue moves
        driver.update(plant.time)
        pose = data.mocap_pos[model.body_mocapid[body]].copy()
        plant.step(plant.input_lower)
        np.testing.assert_array_equal(data.mocap_pos[model.body_mocapid[body]], pose)  # physics keeps it
        driver.update(plant.time)
        spot = laser_spot(model, data)
        assert spot.hit and spot.tissue_mm[0] == pytest.approx(-1.0, abs=1e-9)
        np.testing.assert_allclose(
            spot.world_mm, data.site_xpos[site] * 1e3 + spot.distance_mm * axis, atol=1e-6
        )
        # a still fibre: the spot slides along the oblique ray by the tissue's x shift
        shift = driver.tissue_pose(plant.time)[0] - driver.rest_position_mm
        expected = np.linalg.norm(shift[0] / axis[0] * axis - shift)
        assert spot_error_mm(spot, driver.tumour_point_mm) == pytest.approx(expected, abs=0.02)
        np.testing.assert_allclose(spot.world_mm, rest_spot + shift[0] / axis[0] * axis, atol=0.02)
    assert expected > 0.5
