"""The plant's fast path equals what it replaced: cable forces outside ``mj_tendon``, batched
actuation and tracker records (the real-time factor itself is measured by benchmarks/bench_testbed.py)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.actuation import LeadScrewActuation
from ssmpc.testbed.design import resolve_design
from ssmpc.testbed.mjcf import CableJacobian, build_mjcf, build_model, build_physics_model
from ssmpc.testbed.sensor import AuroraTracker


def _dense_ten_j(model: mujoco.MjModel, data: mujoco.MjData, tendons: np.ndarray) -> np.ndarray:
    dense = np.zeros((len(tendons), model.nv))
    for row, tendon in enumerate(tendons):
        start, count = model.ten_J_rowadr[tendon], model.ten_J_rownnz[tendon]
        dense[row, model.ten_J_colind[start : start + count]] = data.ten_J[start : start + count]
    return dense


@pytest.mark.parametrize("name", ["diamond_70A", "rectangular_70A"])
def test_cable_jacobian_equals_the_full_models_tendon_jacobian(name):
    model, info = build_model(resolve_design(name))
    data = mujoco.MjData(model)
    cables = CableJacobian(model, info.tendons)
    assert (
        cables.model.nv == model.nv and cables.model.ntendon == 4 * resolve_design(name).geometry.notch_count
    )
    rng = np.random.default_rng(0)
    for _ in range(20):
        qpos, qvel = rng.normal(0.0, 0.15, model.nq), rng.normal(0.0, 2.0, model.nv)
        data.qpos[:] = qpos
        mujoco.mj_fwdPosition(model, data)
        reference = _dense_ten_j(model, data, info.tendons)
        np.testing.assert_allclose(cables.jacobian(qpos), reference, rtol=0, atol=1e-15)
        # Lead: the Jacobian at qpos + lead * qvel (hinges integrate linearly).
        data.qpos[:] = qpos + 0.002 * qvel
        mujoco.mj_fwdPosition(model, data)
        ahead = _dense_ten_j(model, data, info.tendons)
        np.testing.assert_allclose(cables.jacobian(qpos, qvel, 0.002), ahead, rtol=0, atol=1e-15)
    assert np.abs(reference).max() > 5e-3  # moment arms ~ the 5.6 mm cable radius


def test_cable_free_model_keeps_bodies_joints_and_named_sites():
    design = resolve_design("diamond_70A")
    full, _ = build_model(design)
    light = build_physics_model(design)
    assert (light.nq, light.nv, light.nbody, light.ngeom, light.ntendon, light.nu) == (
        full.nq,
        full.nv,
        full.nbody,
        full.ngeom,
        0,
        0,
    )
    assert light.nsite == full.nsite - 4 * (design.geometry.notch_count + 2)  # no cable via sites
    for name in ("fibre_tip", "aurora", "tumour"):
        a, b = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name) for m in (light, full))
        np.testing.assert_array_equal(light.site_pos[a], full.site_pos[b])
    np.testing.assert_array_equal(light.body_mass, full.body_mass)
    np.testing.assert_array_equal(light.body_inertia, full.body_inertia)
    np.testing.assert_array_equal(light.jnt_stiffness, full.jnt_stiffness)
    np.testing.assert_array_equal(light.dof_damping, full.dof_damping)
    np.testing.assert_array_equal(light.dof_armature, full.dof_armature)
    np.testing.assert_array_equal(light.opt.gravity, full.opt.gravity)


def test_euler_is_bit_identical_to_implicitfast_without_cables():
    light = build_physics_model(resolve_design("diamond_70A"))
    assert light.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    reference = mujoco.MjModel.from_xml_string(build_mjcf(resolve_design("diamond_70A"), cables=False))
    assert reference.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    states = []
    for model in (light, reference):
        data = mujoco.MjData(model)
        data.qpos[:] = np.linspace(-0.05, 0.05, model.nq)
        model.dof_damping[:] *= 3.0  # as settle() does
        for k in range(300):
            data.qfrc_applied[:] = 1e-3 * np.sin(0.1 * k + np.arange(model.nv))
            mujoco.mj_step(model, data, nstep=5)
        states.append(np.concatenate([data.qpos, data.qvel]))
    assert np.abs(states[0]).max() > 1e-3
    np.testing.assert_array_equal(states[0], states[1])


def _one_model_reference(plant: TestbedPlant, commands: np.ndarray) -> np.ndarray:
    """The plant's physics as it was: the full model's tendon motors, friction and stiffening
    updated every ``nonlinear_update_steps`` steps, tip read after each interval."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(plant.design))
    data = mujoco.MjData(model)
    info = plant._info
    data.qpos[:], data.qvel[:] = plant._physics.qpos, plant._physics.qvel
    mujoco.mj_forward(model, data)
    actuation = LeadScrewActuation(plant.design.actuation, np.random.default_rng(0))
    stiff, chunk = plant.design.stiffness, plant.design.simulation.nonlinear_update_steps
    bend_qpos = model.jnt_qposadr[model.dof_jntid[info.bend_dofs]]
    tips = []
    for command in commands:
        for _ in range(plant._chunks_per_sample):
            tension = actuation.advance(command, chunk * model.opt.timestep)
            speed = data.ten_velocity[info.tendons]
            data.ctrl[info.actuators] = np.maximum(
                tension + plant.design.damping.cable_friction_n * np.tanh(speed / 1e-2), 0.0
            )
            theta = data.qpos[bend_qpos]
            data.qfrc_applied[info.bend_dofs] = (
                -stiff.stiffening_gain
                * info.bend_stiffness
                * theta
                * (np.abs(theta) / info.closing_angle) ** (stiff.stiffening_exponent - 1)
            )
            mujoco.mj_step(model, data, nstep=chunk)
        tips.append(data.site_xpos[info.fibre_site] * 1e3)
    return np.array(tips)


def test_plant_matches_the_one_model_physics_within_a_micrometre_or_two():
    plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0)
    k = np.arange(60)
    commands = np.column_stack(
        [
            0.3 + 1.1 * np.clip(np.sin(0.25 * k), 0, None),  # pulls, releases (decays), rate limits
            0.3 + 0.6 * (k > 30),
            0.3 + 0.5 * (1 + np.sin(0.4 * k)),
            np.full(k.size, 0.3),
        ]
    )
    reference = _one_model_reference(plant, commands)
    tips = []
    for command in commands:
        plant.step(command)
        tips.append(plant.true_measurement()[:3])
    tips = np.array(tips)
    assert np.ptp(reference, axis=0).max() > 15.0  # it really moved
    assert np.abs(tips - reference).max() < 5e-3  # mm; the tracker noise is 0.02 mm


def test_full_model_view_follows_the_physics():
    plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0)
    held = plant.data  # a reference kept across steps (as the tissue driver does) stays current
    before = held.site_xpos[plant._info.fibre_site].copy()
    for _ in range(10):
        plant.step(np.array([1.2, 0.3, 0.8, 0.3]))
    tip = held.site_xpos[plant._info.fibre_site] * 1e3
    assert np.linalg.norm(tip - before * 1e3) > 3.0
    np.testing.assert_allclose(tip, plant.true_measurement()[:3], atol=0.1)  # the last substep's lag
    assert held is plant.data
    np.testing.assert_array_equal(plant.data.qpos, plant._physics.qpos)
    np.testing.assert_array_equal(plant.data.qvel, plant._physics.qvel)
    assert plant.data.time == pytest.approx(plant.time)
    # actuator forces of the full model = the tensions the plant applied; tendon velocities current.
    np.testing.assert_allclose(plant.tendon_forces, plant._tension, atol=1e-12)
    assert np.all(plant.tendon_forces > 0.29)
    expected = _dense_ten_j(plant.model, plant.data, plant._info.tendons) @ plant.data.qvel
    np.testing.assert_allclose(plant.data.ten_velocity[plant._info.tendons], expected, atol=1e-12)
    fresh = mujoco.MjData(plant.model)
    fresh.qpos[:] = plant.data.qpos
    fresh.mocap_pos[:], fresh.mocap_quat[:] = plant.data.mocap_pos, plant.data.mocap_quat
    mujoco.mj_kinematics(plant.model, fresh)
    np.testing.assert_allclose(plant.data.site_xpos, fresh.site_xpos, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    start=st.lists(st.floats(0.3, 1.5), min_size=4, max_size=4),
    command=st.lists(st.floats(0.3, 1.5), min_size=4, max_size=4),
    count=st.integers(1, 12),
    duration=st.sampled_from([0.0005, 0.0025, 0.01]),
)
def test_advance_many_equals_repeated_advance(start, command, count, duration):
    config = resolve_design("diamond_70A").actuation
    batched, stepped = LeadScrewActuation(config, None), LeadScrewActuation(config, None)
    batched.reset(np.array(start))
    stepped.reset(np.array(start))
    rows = batched.advance_many(np.array(command), duration, count)
    expected = np.array([stepped.advance(np.array(command), duration).copy() for _ in range(count)])
    assert rows.shape == (count, 4)
    np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batched.tension, stepped.tension, rtol=0, atol=1e-12)


def test_record_many_equals_record_and_interpolation_is_unchanged():
    config = resolve_design("diamond_70A").sensor
    one, many = (
        AuroraTracker(config, np.random.default_rng(1)),
        AuroraTracker(config, np.random.default_rng(1)),
    )
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.001, 0.004, 600))
    positions, rotations = rng.normal(size=(600, 3)), rng.normal(size=(600, 3, 3))
    for t, p, r in zip(times, positions, rotations, strict=True):
        one.record(t, p, r)
    for block in np.array_split(np.arange(600), 37):
        many.record_many(list(times[block]), positions[block], rotations[block])
    assert [h[0] for h in one._history] == [h[0] for h in many._history]
    kept = [h[0] for h in one._history]
    assert kept[-1] - kept[0] < one._history_s + 0.005  # old records dropped
    for query in rng.uniform(kept[0] - 0.01, kept[-1] + 0.01, 300):
        p_one, r_one = one._true_pose(query)
        p_many, _ = many._true_pose(query)
        np.testing.assert_array_equal(p_one, p_many)
        # against a plain searchsorted interpolation
        k = int(np.searchsorted(kept, query))
        if 0 < k < len(kept):
            (t0, p0, _), (t1, p1, _) = one._history[k - 1], one._history[k]
            w = (query - t0) / (t1 - t0)
            np.testing.assert_allclose(p_one, (1 - w) * p0 + w * p1, rtol=0, atol=1e-12)
    assert math.isclose(float(times[-1]), one._history[-1][0])


_CHAIN = """
<mujoco>
  <worldbody>
    <body name="b1" pos="0 0 0">
      <joint type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
      <site name="s1" pos="0.05 0.01 0"/>
      <body name="b2" pos="0.1 0 0" quat="0.9 0 0.1 0.3">
        <joint type="hinge" axis="0 1 0" pos="0.01 0 0"/>
        <joint type="slide" axis="1 0 0"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
        <site name="s2" pos="0.05 0.01 0.005"/>
        <body name="b3" pos="0.1 0 0">
          <joint type="hinge" axis="0 0.6 0.8" ref="0.2"/>
          <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
          <site name="s3" pos="0.05 -0.01 0"/>
        </body>
      </body>
    </body>
    <body name="other" pos="0 0.3 0">
      <joint type="slide" axis="0 1 0"/>
      <geom type="sphere" size="0.01"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="through"><site site="s1"/><site site="s2"/><site site="s3"/></spatial>
    <spatial name="skipping"><site site="s1"/><site site="s3"/></spatial>
  </tendon>
</mujoco>
"""


@pytest.mark.parametrize("tendons, segments", [([0], True), ([0, 1], False)])
def test_cable_jacobian_on_other_layouts(tendons, segments):
    # A chain with a slide joint, a rotated body, a joint reference and a joint off the cable path
    # (segment model, general qpos map); a tendon skipping a body falls back to the full model.
    model = mujoco.MjModel.from_xml_string(_CHAIN)
    data = mujoco.MjData(model)
    cables = CableJacobian(model, np.array(tendons))
    assert cables._segments is segments
    rng = np.random.default_rng(1)
    for _ in range(10):
        qpos, qvel = rng.normal(0.0, 0.4, model.nq), rng.normal(0.0, 1.0, model.nv)
        for lead in (0.0, 0.01):
            data.qpos[:] = qpos + lead * qvel
            mujoco.mj_fwdPosition(model, data)
            np.testing.assert_allclose(
                cables.jacobian(qpos, qvel, lead), _dense_ten_j(model, data, tendons), rtol=0, atol=1e-14
            )
    assert np.abs(cables.matrix[:, :4]).max() > 1e-3 and np.all(cables.matrix[:, 4] == 0.0)
