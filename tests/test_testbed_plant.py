"""The testbed plant: interface, input validation, determinism and real physical behaviour."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssmpc.testbed import SimulationUnstableError, TestbedPlant
from ssmpc.testbed.design import load_design
from ssmpc.testbed.mjcf import CABLE_NAMES, build_mjcf


@pytest.fixture(scope="module")
def plant():
    return TestbedPlant("diamond_70A", seed=0, sensor_noise_mm=0.0, dropout_probability=0.0)


def _static_tip(plant, tensions, hold=1.0):
    plant.reset()
    plant.settle(np.asarray(tensions, float), hold, damping_scale=8.0)
    plant.settle(np.asarray(tensions, float), 0.25)
    return plant.true_measurement()[:3]


def test_interface(plant):
    assert plant.measurement_names == ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")
    assert plant.input_names == ("tension_y_pos", "tension_y_neg", "tension_z_pos", "tension_z_neg")
    np.testing.assert_allclose(plant.input_lower, 0.3)
    np.testing.assert_allclose(plant.input_upper, 1.5)
    assert plant.sample_period == pytest.approx(1 / 40)
    assert plant.latency_s == pytest.approx(0.03)  # what track() delays the reference by
    first = plant.reset()
    assert first.shape == (6,) and plant.time == 0.0
    y = plant.step(plant.input_lower)
    assert y.shape == (6,) and plant.time == pytest.approx(plant.sample_period)
    assert plant.applied_tensions.shape == (4,)
    truth = plant.true_measurement()
    assert np.linalg.norm(truth[:3] - truth[3:]) == pytest.approx(1.0, abs=1e-9)  # feature points 1 mm apart
    assert plant.model.nu == 4 and plant.data is not None
    ports, stamps, numbers, tracking, quality = plant.tracker.get_frame()
    assert len(tracking) == 1 and tracking[0].shape == (4, 4)


def test_mjcf_structure():
    xml = build_mjcf(TestbedPlant("diamond_70A").design)
    assert xml.count('type="hinge"') == 39
    assert 'integrator="implicitfast"' in xml and 'timestep="0.0005"' in xml
    assert all(f'<spatial name="{c}"' in xml for c in CABLE_NAMES)
    assert 'mocap="true"' in xml and 'group="3"' in xml and 'name="fibre_tip"' in xml


def test_fibre_tip_and_tissue_hooks(plant):
    plant.reset()
    import mujoco

    site = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip")
    body = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "tissue")
    assert plant.model.body_mocapid[body] >= 0
    tip = plant.data.site_xpos[site] * 1e3
    face = plant.data.mocap_pos[plant.model.body_mocapid[body]] * 1e3 - np.array([1.0, 0, 0])
    assert face[0] - tip[0] == pytest.approx(20.0, abs=1e-6)
    # With gravity off the fibre points along +x at rest.
    straight = TestbedPlant("diamond_70A", gravity=(0.0, 0.0, 0.0))
    axis = straight.data.site_xmat[site].reshape(3, 3)[:, 0]
    assert axis[0] > 0.9999


@pytest.mark.parametrize(
    "bad", [np.array([0.2, 0.3, 0.3, 0.3]), np.array([0.3, 0.3, 1.6, 0.3]), np.array([0.3, np.nan, 0.3, 0.3])]
)
def test_commands_outside_limits_name_the_input(plant, bad):
    name = plant.input_names[int(np.flatnonzero((bad < 0.3) | (bad > 1.5) | np.isnan(bad))[0])]
    with pytest.raises(ValueError, match=name):
        plant.step(bad)
    with pytest.raises(ValueError, match="shape"):
        plant.step(np.ones(3) * 0.5)


def test_determinism_with_seed():
    u = np.array([0.9, 0.3, 0.5, 0.3])
    runs = []
    for seed in (3, 3, 4):
        p = TestbedPlant("diamond_70A", seed=seed)
        runs.append(np.array([p.step(u) for _ in range(20)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(np.nan_to_num(runs[0]), np.nan_to_num(runs[2]))


def test_sag_is_along_gravity():
    down = TestbedPlant("diamond_70A", sensor_noise_mm=0.0).true_measurement()[:3]
    none = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, gravity=(0, 0, 0)).true_measurement()[:3]
    side = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, gravity=(0, 9.81, 0)).true_measurement()[:3]
    sag = down - none
    assert sag[2] < -15.0 and abs(sag[1]) < 0.05 * abs(sag[2])  # several cm soft body: large sag
    assert none[1:] == pytest.approx([0.0, 0.0], abs=0.05)
    # Gravity along +y sags the tip along +y; less than along z (the stiffer bending axis is y).
    assert 0.6 * -sag[2] < side[1] - none[1] < 0.95 * -sag[2]
    assert abs(side[2] - none[2]) < 0.1 * (side[1] - none[1])
    assert down[0] < none[0] - 1.0  # large-rotation geometry: the bent body shortens along x


def test_twist_under_gravity():
    # The payload's centre of mass is off the axis: transverse gravity twists the body.
    loaded = TestbedPlant("diamond_70A").twist_angle
    free = TestbedPlant("diamond_70A", gravity=(0, 0, 0)).twist_angle
    assert abs(loaded - free) > np.radians(0.1)


def test_deflection_monotone_in_tension(plant):
    lo = plant.input_lower
    ys = [_static_tip(plant, lo + np.array([d, 0, 0, 0]))[1] for d in (0.0, 0.3, 0.6, 0.9, 1.2)]
    assert np.all(np.diff(ys) > 1.0), ys
    # Nonlinear: notches stiffen as gaps close, so equal tension steps give shrinking increments.
    assert np.diff(ys)[-1] < 0.9 * np.diff(ys)[0]


def test_bending_anisotropy(plant):
    lo = plant.input_lower
    pull = 0.3

    def compliance(p):
        rest = _static_tip(p, lo)
        dy = _static_tip(p, lo + np.array([pull, 0, 0, 0]))[1] - rest[1]
        dz = 0.5 * (
            _static_tip(p, lo + np.array([0, 0, pull, 0]))[2]
            - _static_tip(p, lo + np.array([0, 0, 0, pull]))[2]
        )
        return dy, dz

    # Without gravity: the diamond notches make the body stiffer for tip motion along y than z.
    dy, dz = compliance(TestbedPlant("diamond_70A", sensor_noise_mm=0.0, gravity=(0.0, 0.0, 0.0)))
    assert dy > 2.0 and dz > 2.0
    assert dy < 0.96 * dz
    # Under gravity the sagged body's z notches are partly closed: z becomes the stiffer axis.
    dy_g, dz_g = compliance(plant)
    assert dz_g < 0.92 * dy_g


def test_cables_never_push(plant):
    plant.reset()
    rng = np.random.default_rng(0)
    forces = []
    for _ in range(80):
        plant.step(rng.uniform(plant.input_lower, plant.input_upper))
        forces.append(plant.tendon_forces)
        # Each tendon force acts to shorten its cable: generalized force = -T dL/dq.
    forces = np.array(forces)
    assert np.all(forces >= 0.0)
    lo, hi = plant.model.actuator_forcerange[:, 0], plant.model.actuator_gear[:, 0]
    assert np.all(lo >= 0.0) and np.all(hi < 0.0)


def test_twist_under_asymmetric_actuation(plant):
    lo = plant.input_lower
    _static_tip(plant, lo)
    base = plant.twist_angle
    _static_tip(plant, lo + np.array([1.0, 0, 0, 0]))
    pulled = plant.twist_angle
    _static_tip(plant, lo + np.array([0, 1.0, 0, 0]))
    opposite = plant.twist_angle
    assert abs(pulled - base) > np.radians(0.3)
    assert np.sign(pulled - base) == -np.sign(opposite - base) or abs(opposite - pulled) > np.radians(0.3)


def test_actuation_lag_and_rate_limit():
    p = TestbedPlant("diamond_70A", seed=1)
    lo = p.input_lower
    target = lo + np.array([1.2, 0, 0, 0])
    tension = []
    for _ in range(8):
        p.step(target)
        tension.append(p.actuation.tension[0])
    tension = np.array(tension)
    # 30 N/s rate limit: at most 0.75 N per 25 ms sample, then the 30 ms lag closes the gap.
    assert tension[0] - lo[0] <= 30.0 * 0.025 + 1e-9
    assert 1.3 < tension[3] < 1.5 and tension[-1] == pytest.approx(1.5, abs=0.01)
    # Load cells read the applied tension with noise (~5 mN).
    readings = np.array([p.actuation.read_load_cells() for _ in range(400)])
    assert readings[:, 0].mean() == pytest.approx(p.actuation.tension[0], abs=2e-3)
    assert readings[:, 0].std() == pytest.approx(0.005, rel=0.2)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command=st.lists(st.floats(-1.0, 3.0) | st.just(float("nan")), min_size=4, max_size=4))
def test_command_validation_property(plant, command):
    command = np.array(command)
    bad = np.flatnonzero(~((command >= 0.3) & (command <= 1.5)))
    if bad.size:
        with pytest.raises(ValueError, match=plant.input_names[int(bad[0])]):
            plant.step(command)
    else:
        assert plant.step(command).shape == (6,)


UNSTABLE_CASE = Path(__file__).parent / "data" / "unstable_bang_bang"


def test_bang_bang_commands_on_a_soft_heavy_design_stay_stable():
    """25 bang-bang commands that grew an oscillation of the held notch stiffening until MuJoCo
    reset (a diamond_90A population point): the plant now updates the stiffening every step
    while a joint is fast, so the run stays finite at physical speeds."""
    plant = TestbedPlant(load_design(UNSTABLE_CASE / "design.toml"), seed=0)
    commands = np.loadtxt(UNSTABLE_CASE / "commands.csv", delimiter=",", skiprows=2)
    speeds = []
    for command in commands:
        plant.step(command)
        speeds.append(np.max(np.abs(plant.data.qvel)))
    assert np.all(np.isfinite(plant.true_measurement()))
    assert max(speeds) < 100.0  # rad/s; the unstable run passed 300 before MuJoCo reset
    assert plant.time == pytest.approx(len(commands) * plant.sample_period)


def test_an_unstable_simulation_raises_instead_of_resetting(plant):
    plant.reset()
    plant._physics.qvel[:] = 1e200  # what a diverging integration leaves behind
    seen: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(seen.append)  # MuJoCo's own report, not MUJOCO_LOG.TXT in the cwd
    try:
        with pytest.raises(SimulationUnstableError, match=r"went unstable between t = 0\.0000 s.*0\.3, 0\.3"):
            plant.step(plant.input_lower)
    finally:
        mujoco.set_mju_user_warning(previous)
        plant.reset()  # the shared plant goes back clean whatever happened
    assert any("unstable" in message for message in seen)
    assert np.all(np.isfinite(plant.step(plant.input_lower)))  # no stale warning after reset


def test_ordinary_runs_never_take_the_per_step_stiffening_path(monkeypatch):
    """Full-range random bang-bang tensions on a shipped design stay below the speed at which the
    stiffening is updated every step, so the results are those of the held update."""
    import ssmpc.testbed.plant as plant_module

    rng = np.random.default_rng(3)
    logs = []
    for speed in (plant_module._SUBSTEP_SPEED, np.inf):
        monkeypatch.setattr(plant_module, "_SUBSTEP_SPEED", speed)
        plant = TestbedPlant("rectangular_70A", seed=0)
        commands = np.where(rng.random((120, 4)) < 0.5, plant.input_lower, plant.input_upper)
        logs.append(np.array([plant.step(u) for u in commands]))
        rng = np.random.default_rng(3)
    np.testing.assert_array_equal(logs[0], logs[1])
