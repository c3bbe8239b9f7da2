"""Tumour motion (Lujan respiration + cardiac), Stewart platform kinematics and the tissue driver."""

from __future__ import annotations

import math

import matplotlib
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.testbed.tissue import (
    StewartPlatform,
    StewartPlatformConfig,
    TissueDriver,
    TumourMotion,
    TumourMotionConfig,
    plot_tumour_motion,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
    rotvec_to_quat,
)

matplotlib.use("Agg")

SCENE = """
<mujoco>
  <worldbody>
    <body name="fibre" mocap="true">
      <geom type="sphere" size="0.002"/>
      <site name="fibre_tip"/>
    </body>
    <body name="tissue" mocap="true" pos="0.021 0 0">
      <geom type="box" size="0.001 0.03 0.03" group="3"/>
    </body>
    <body name="arm" pos="0 0 -0.05"><geom type="box" size="0.01 0.01 0.01"/></body>
  </worldbody>
</mujoco>
"""

STILL = {"amplitude_jitter": 0.0, "period_jitter": 0.0, "cardiac_amplitude_mm": (0.0, 0.0, 0.0)}


def breathing_only(**changes) -> TumourMotion:
    return TumourMotion(TumourMotionConfig(**{**STILL, **changes}), seed=0)


# --------------------------------------------------------------------------- rotations
def test_quaternion_helpers_agree_with_mujoco() -> None:
    rng = np.random.default_rng(3)
    rotvec = rng.normal(size=(20, 3))
    quat = rotvec_to_quat(rotvec)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    for q in quat:
        expected = np.zeros(9)
        mujoco.mju_quat2Mat(expected, q)
        np.testing.assert_allclose(quat_to_matrix(q), expected.reshape(3, 3), atol=1e-12)
    small = rotvec[:5] * 1e-3
    np.testing.assert_allclose(quat_to_rotvec(rotvec_to_quat(small)), small, atol=1e-14)
    composed = quat_multiply(quat[0], quat[1])
    np.testing.assert_allclose(
        quat_to_matrix(composed), quat_to_matrix(quat[0]) @ quat_to_matrix(quat[1]), atol=1e-12
    )


# --------------------------------------------------------------------------- Lujan waveform
def test_lujan_waveform_matches_the_formula_period_and_peak_to_peak() -> None:
    excursion = (0.5, -2.0, 4.0)
    motion = breathing_only(period_s=4.0, shape_n=2, phase_rad=0.3, respiration_excursion_mm=excursion)
    t = np.arange(0.0, 20.0, 1e-3)
    position, _ = motion.pose(t)
    lujan = np.cos(np.pi * t / 4.0 - 0.3) ** 4  # z0 - b cos^{2n}(pi t / tau - phi) with z0 = 0, b = -e
    np.testing.assert_allclose(position, lujan[:, None] * np.array(excursion), atol=1e-12)
    shifted, _ = motion.pose(t + 4.0)
    np.testing.assert_allclose(shifted, position, atol=1e-12)
    wrong, _ = motion.pose(t + 3.6)
    assert np.max(np.abs(wrong - position)) > 1.0
    np.testing.assert_allclose(np.ptp(position, axis=0), np.abs(excursion), rtol=1e-6)


@pytest.mark.parametrize(("n", "mean"), [(1, 1 / 2), (2, 3 / 8), (3, 5 / 16)])
def test_lujan_shape_dwells_at_end_exhale(n: int, mean: float) -> None:
    motion = breathing_only(shape_n=n, respiration_excursion_mm=(0.0, 0.0, 1.0))
    t = np.arange(0.0, 40.0, 1e-3)
    z = motion.pose(t)[0][:, 2]
    assert z[0] == pytest.approx(0.0, abs=1e-12)  # phi = pi/2: starts at end-exhale
    assert np.mean(z) == pytest.approx(mean, abs=1e-3)  # mean of cos^{2n} = (2n-1)!!/(2n)!!
    near_exhale = np.mean(z < 0.1)
    near_inhale = np.mean(z > 0.9)
    # fraction of a cycle with cos^{2n} below 0.1 / above 0.9
    assert near_exhale == pytest.approx(1 - 2 / np.pi * np.arccos(0.1 ** (1 / (2 * n))), abs=2e-3)
    assert near_inhale == pytest.approx(2 / np.pi * np.arccos(0.9 ** (1 / (2 * n))), abs=2e-3)
    if n == 1:
        assert near_exhale == pytest.approx(near_inhale, abs=0.01)
    else:
        assert near_exhale > 2.0 * near_inhale
        assert near_exhale > 0.35


def test_cardiac_frequency_by_fft() -> None:
    for frequency in (1.0, 1.2):
        motion = TumourMotion(TumourMotionConfig(cardiac_frequency_hz=frequency), seed=5)
        dt, duration = 0.01, 200.0
        t = np.arange(0.0, duration, dt)
        z = motion.pose(t)[0][:, 2]
        spectrum = np.abs(np.fft.rfft((z - z.mean()) * np.hanning(z.size)))
        freqs = np.fft.rfftfreq(z.size, dt)
        band = (freqs > 0.8) & (freqs < 3.0)
        peak = freqs[band][np.argmax(spectrum[band])]
        assert peak == pytest.approx(frequency, abs=0.01)
        # amplitude of the cardiac line (Hann window: coherent gain 1/2)
        amplitude = 4.0 * spectrum[band].max() / z.size
        assert amplitude == pytest.approx(1.0, rel=0.1)


def test_determinism_and_variation_between_seeds() -> None:
    t = np.linspace(0.0, 60.0, 3001)
    a = TumourMotion(seed=7).pose(t)
    b = TumourMotion(seed=7).pose(t)
    c = TumourMotion(seed=8).pose(t)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert np.max(np.abs(a[0] - c[0])) > 0.3
    late_first = TumourMotion(seed=7)
    late = late_first.pose(t[::-1])[0][::-1]  # order of the calls does not matter
    np.testing.assert_array_equal(late, a[0])


def test_cycle_to_cycle_variation_is_random_and_smooth() -> None:
    config = TumourMotionConfig(amplitude_jitter=0.1, period_jitter=0.1, cardiac_amplitude_mm=(0.0, 0.0, 0.0))
    motion = TumourMotion(config, seed=2)
    dt = 1e-3
    t = np.arange(0.0, 400.0, dt)
    z = motion.pose(t)[0][:, 2]
    wave, depth = motion.breathing(t)
    starts = np.flatnonzero(np.diff(depth) != 0) + 1
    cycles = np.split(z, starts)[1:-1]
    peaks = np.array([c.max() for c in cycles]) / 4.0
    periods = np.diff(t[starts])
    assert len(cycles) > 80
    assert np.std(peaks) == pytest.approx(0.1, rel=0.3)
    assert np.mean(peaks) == pytest.approx(1.0, abs=0.04)
    assert np.std(periods) / 4.0 == pytest.approx(0.1, rel=0.3)
    # every cycle boundary is an end-exhale: the position is continuous and flat there
    np.testing.assert_allclose(wave[starts], 0.0, atol=1e-9)
    velocity = np.diff(z) / dt
    assert np.max(np.abs(np.diff(z))) < 0.02
    jumps = np.abs(np.diff(velocity))  # |acceleration| * dt
    assert np.max(jumps) < 0.05
    assert np.max(jumps[starts - 1]) < 1e-4  # no velocity or acceleration jump at the boundaries


def test_pose_is_vectorised_and_rotations_small() -> None:
    motion = TumourMotion(seed=1)
    position, quaternion = motion.pose(1.3)
    assert position.shape == (3,) and quaternion.shape == (4,)
    t = np.linspace(0.0, 30.0, 301)
    positions, quaternions = motion.pose(t)
    assert positions.shape == (301, 3) and quaternions.shape == (301, 4)
    np.testing.assert_allclose(positions[13], motion.pose(t[13])[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(quaternions, axis=1), 1.0, atol=1e-12)
    angle = np.degrees(np.linalg.norm(quat_to_rotvec(quaternions), axis=1))
    assert 0.3 < angle.max() < 1.2  # default exhale-to-inhale rotation ~0.7 deg
    with pytest.raises(ValueError, match="`t`"):
        motion.pose([-1.0, 0.0])


# --------------------------------------------------------------------------- configuration
def test_configs_round_trip_and_reject_bad_fields() -> None:
    config = TumourMotionConfig(period_s=6.0, shape_n=3, respiration_excursion_mm=(1, 2, 3))
    assert TumourMotionConfig.from_dict(config.to_dict()) == config
    platform = StewartPlatformConfig(leg_max_mm=130.0)
    assert StewartPlatformConfig.from_dict(platform.to_dict()) == platform
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['period'\]"):
        TumourMotionConfig.from_dict({"period": 3.0})
    with pytest.raises(ValueError, match=r"`respiration_excursion_mm` must hold 3 numbers; received 2"):
        TumourMotionConfig(respiration_excursion_mm=(1.0, 2.0))
    with pytest.raises(TypeError, match="`shape_n` must be a number; received '2'"):
        TumourMotionConfig(shape_n="2")
    with pytest.raises(ValueError, match="`leg_min_mm` must be < `leg_max_mm`"):
        StewartPlatformConfig(leg_min_mm=120.0, leg_max_mm=110.0)
    with pytest.raises(ValueError, match="rest leg length 111.264 mm must lie within the stroke"):
        StewartPlatform(StewartPlatformConfig(leg_min_mm=115.0))
    with pytest.raises(ValueError, match="`mount_quaternion_wxyz` must be a unit quaternion"):
        StewartPlatformConfig(mount_quaternion_wxyz=(1.0, 1.0, 0.0, 0.0))


@settings(max_examples=60, deadline=None)
@given(period=st.floats(allow_nan=True, allow_infinity=True), jitter=st.floats(-1.0, 1.0))
def test_motion_config_validation_property(period: float, jitter: float) -> None:
    ok = math.isfinite(period) and 2.0 <= period <= 8.0
    ok_jitter = 0.0 <= jitter <= 0.3
    if ok and ok_jitter:
        assert TumourMotionConfig(period_s=period, period_jitter=jitter).period_s == period
    elif not ok:
        with pytest.raises(ValueError, match="`period_s` must be"):
            TumourMotionConfig(period_s=period, period_jitter=0.0)
    else:
        with pytest.raises(ValueError, match=rf"`period_jitter` must be in \[0.0, 0.3\]; received {jitter}"):
            TumourMotionConfig(period_jitter=jitter)


# --------------------------------------------------------------------------- Stewart platform
def test_inverse_kinematics_known_values() -> None:
    platform = StewartPlatform()
    cfg = platform.config
    # rest: every leg spans the base joint at +-10 deg and the top joint at -+50 deg
    b = cfg.base_radius_mm * np.array([math.cos(math.radians(10)), math.sin(math.radians(10))])
    p = cfg.platform_radius_mm * np.array([math.cos(math.radians(50)), math.sin(math.radians(50))])
    horizontal = np.linalg.norm(b - p)
    np.testing.assert_allclose(platform.nominal_leg_lengths, math.hypot(horizontal, 100.0), atol=1e-10)
    # the default mount faces -x: moving the tissue 5 mm along -x lifts the top by 5 mm
    lifted = platform.inverse_kinematics([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(lifted, math.hypot(horizontal, 105.0), atol=1e-10)
    # a rotation about the platform axis lengthens and shortens alternate legs
    twisted = platform.inverse_kinematics([0.0, 0.0, 0.0], rotvec_to_quat([0.05, 0.0, 0.0]))
    assert np.ptp(twisted) > 1.0
    np.testing.assert_allclose(twisted[0::2], twisted[0], atol=1e-10)


@settings(max_examples=30, deadline=None)
@given(
    position=st.lists(st.floats(-8.0, 8.0), min_size=3, max_size=3),
    rotvec=st.lists(st.floats(-0.08, 0.08), min_size=3, max_size=3),
)
def test_ik_fk_round_trip(position: list[float], rotvec: list[float]) -> None:
    platform = StewartPlatform()
    quaternion = rotvec_to_quat(np.array(rotvec))
    legs = platform.inverse_kinematics(position, quaternion)
    found_position, found_quaternion = platform.forward_kinematics(legs)
    np.testing.assert_allclose(found_position, position, atol=1e-6)
    np.testing.assert_allclose(platform.inverse_kinematics(found_position, found_quaternion), legs, atol=1e-9)
    # the same rotation (q and -q are the same rotation)
    assert abs(abs(np.dot(found_quaternion, quaternion)) - 1.0) < 1e-9


def test_batched_ik_and_trajectory_within_stroke() -> None:
    platform = StewartPlatform()
    motion = TumourMotion(seed=4)
    t = np.arange(0.0, 30.0, 0.02)
    positions, quaternions = motion.pose(t)
    legs = platform.check_trajectory(positions, quaternions, time=t)
    assert legs.shape == (t.size, 6)
    np.testing.assert_allclose(
        legs[100], platform.inverse_kinematics(positions[100], quaternions[100]), atol=1e-12
    )
    assert np.all((legs > 98.0) & (legs < 125.0))


def test_trajectory_beyond_the_stroke_is_refused_naming_the_leg() -> None:
    platform = StewartPlatform()
    positions = np.zeros((20, 3))
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (20, 1))
    quaternions[7] = rotvec_to_quat([0.0, 0.4, 0.0])  # tilt: some legs stretch, some shrink
    legs = platform.inverse_kinematics(positions[7], quaternions[7])
    out = np.flatnonzero((legs < 98.0) | (legs > 125.0))
    assert out.size > 0
    first = int(out[0])
    with pytest.raises(
        ValueError,
        match=rf"leg {first} would be {legs[first]:.3f} mm at time index 7 \(t = 0.7 s\); "
        r"the stroke is \[98.0, 125.0\] mm",
    ):
        platform.check_trajectory(positions, quaternions, time=np.arange(20) * 0.1)
    big = TumourMotion(TumourMotionConfig(respiration_excursion_mm=(30.0, 0.0, 0.0)), seed=0)
    with pytest.raises(ValueError, match=r"leg \d would be 9\d\.\d{3} mm at time index \d+"):
        platform.check_trajectory(*big.pose(np.arange(0.0, 8.0, 0.05)))


@settings(max_examples=50, deadline=None)
@given(
    position=st.lists(st.floats(-40.0, 40.0), min_size=3, max_size=3),
    rotvec=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
)
def test_stroke_check_property(position: list[float], rotvec: list[float]) -> None:
    platform = StewartPlatform()
    quaternion = rotvec_to_quat(np.array(rotvec))
    legs = platform.inverse_kinematics(position, quaternion)
    outside = np.flatnonzero((legs < 98.0) | (legs > 125.0))
    if outside.size:
        with pytest.raises(
            ValueError, match=rf"leg {outside[0]} would be {legs[outside[0]]:.3f} mm at time index 0"
        ):
            platform.check_trajectory(position, quaternion)
    else:
        np.testing.assert_allclose(platform.check_trajectory(position, quaternion)[0], legs, atol=1e-12)


# --------------------------------------------------------------------------- driver in MuJoCo
@pytest.mark.parametrize("rest_quat", ["1 0 0 0", "0.9238795 0 0.3826834 0"])
def test_tissue_driver_moves_the_mocap_body_and_tracks_the_tumour_point(rest_quat: str) -> None:
    model = mujoco.MjModel.from_xml_string(
        SCENE.replace('pos="0.021 0 0"', f'pos="0.021 0 0" quat="{rest_quat}"')
    )
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    motion = TumourMotion(seed=3)
    driver = TissueDriver(model, data, motion, StewartPlatform())
    body = model.body("tissue").id
    rest = quat_to_matrix(model.body_quat[body])
    if rest_quat == "1 0 0 0":
        np.testing.assert_allclose(
            driver.tumour_point_mm, [-1.0, 0.0, 0.0], atol=1e-9
        )  # front face on the axis
    else:  # the face tilted by 45 deg about y is hit at x = 21 - sqrt(2) mm
        np.testing.assert_allclose(rest @ driver.tumour_point_mm, [-math.sqrt(2.0), 0.0, 0.0], atol=1e-6)
    for t in (0.0, 1.7, 2.0, 9.3):
        driver.update(t)
        displacement, quaternion = motion.pose(t)
        expected = np.array([21.0, 0.0, 0.0]) + displacement
        np.testing.assert_allclose(data.mocap_pos[model.body_mocapid[body]] * 1e3, expected, atol=1e-9)
        # xpos/xmat are up to date (mj_kinematics was called)
        rotation = data.xmat[body].reshape(3, 3)
        world = data.xpos[body] * 1e3 + rotation @ driver.tumour_point_mm
        np.testing.assert_allclose(driver.tumour_point_world(t), world, atol=1e-9)
        np.testing.assert_allclose(rotation, quat_to_matrix(quaternion) @ rest, atol=1e-9)
    np.testing.assert_allclose(driver.tumour_point_world(np.array([1.7, 9.3]))[1], world, atol=1e-9)
    assert driver.check(20.0).shape == (2001, 6)


def test_tissue_driver_rejects_wrong_bodies_and_unreachable_motion() -> None:
    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    platform = StewartPlatform()
    with pytest.raises(ValueError, match="`body` must be a mocap body.*'arm'"):
        TissueDriver(model, data, TumourMotion(), platform, body="arm")
    with pytest.raises(ValueError, match="`body` must name a body.*'liver'"):
        TissueDriver(model, data, TumourMotion(), platform, body="liver")
    data.mocap_pos[model.body("fibre").mocapid[0]] = [0.0, 0.05, 0.0]  # fibre aims beside the tissue
    mujoco.mj_kinematics(model, data)
    with pytest.raises(ValueError, match="misses the tissue at rest"):
        TissueDriver(model, data, TumourMotion(), platform)
    big = TumourMotion(TumourMotionConfig(respiration_excursion_mm=(30.0, 0.0, 0.0)), seed=0)
    driver = TissueDriver(model, data, big, platform, tumour_point_mm=(-1.0, 0.0, 0.0))
    driver.update(0.0)
    with pytest.raises(ValueError, match=r"leg \d would be .* at time index 0 \(t = 2 s\)"):
        driver.update(2.0)


def test_plot_tumour_motion_returns_figure_and_axes() -> None:
    motion = TumourMotion(seed=0)
    fig, ax = plot_tumour_motion(motion, 8.0)
    assert len(ax.lines) == 3 and ax.get_xlim()[1] >= 8.0
    z = ax.lines[2].get_ydata()
    assert np.max(z) == pytest.approx(4.0 * motion.breathing(2.0)[1][0] + 1.0, abs=0.5)
    fig2, ax2 = plot_tumour_motion(motion, 2.0, ax=ax)
    assert fig2 is fig and ax2 is ax and len(ax.lines) == 6
