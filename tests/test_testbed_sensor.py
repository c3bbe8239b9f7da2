"""The simulated Aurora: rate, latency, noise and dropped-frame statistics, frame layout."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.design import resolve_design


def _drive(plant, n, amplitude=0.4, frequency=1.0):
    measured, truth = [], []
    for k in range(n):
        phase = 2 * np.pi * frequency * k * plant.sample_period
        u = plant.input_lower + np.array(
            [amplitude * (1 + np.sin(phase)) / 2, 0, amplitude * (1 + np.cos(phase)) / 2, 0]
        )
        measured.append(plant.step(u))
        truth.append(plant.true_measurement())
    return np.array(measured), np.array(truth)


def test_rate_and_frame_layout():
    plant = TestbedPlant("diamond_70A", seed=0)
    stamps, numbers = [], []
    for _ in range(40):
        plant.step(plant.input_lower)
        ports, times, frames, tracking, quality = plant.tracker.get_frame()
        assert ports == [10] and len(tracking) == 1 and tracking[0].shape == (4, 4)
        stamps.append(times[0])
        numbers.append(frames[0])
        if np.isfinite(quality[0]):
            np.testing.assert_allclose(tracking[0][3], [0, 0, 0, 1])
            np.testing.assert_allclose(tracking[0][:3, 3], plant.tracker.last_measurement[:3])
    assert np.diff(stamps) == pytest.approx(np.full(39, 1 / 40))
    assert np.all(np.diff(numbers) == 1)


def test_latency_is_exact_for_a_whole_number_of_samples():
    design = resolve_design("diamond_70A").replace(
        sensor={"latency_s": 0.05, "noise_mm": 0.0, "orientation_noise_mrad": 0.0, "dropout_probability": 0.0}
    )
    measured, truth = _drive(TestbedPlant(design), 60)
    np.testing.assert_allclose(measured[2:], truth[:-2], atol=1e-9)
    assert np.max(np.abs(measured[2:] - truth[2:])) > 0.5  # it is really delayed


def test_default_latency_about_30ms():
    plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0)
    measured, truth = _drive(plant, 160, amplitude=0.6, frequency=0.7)
    t = np.arange(1, 161) * plant.sample_period
    shifts = np.arange(0.0, 0.0601, 0.001)
    errors = [np.mean((measured[20:, 1] - np.interp(t[20:] - s, t, truth[:, 1])) ** 2) for s in shifts]
    assert shifts[int(np.argmin(errors))] == pytest.approx(0.030, abs=0.004)


def test_noise_statistics():
    plant = TestbedPlant("diamond_70A", seed=5, sensor_noise_mm=0.1, dropout_probability=0.0)
    truth = plant.true_measurement()
    measured = np.array([plant.step(plant.input_lower) for _ in range(400)])
    residual = measured - truth
    assert residual.mean(axis=0) == pytest.approx(np.zeros(6), abs=0.02)
    assert residual.std(axis=0) == pytest.approx(np.full(6, 0.1), rel=0.15)
    # Independent axes: the tip x and y noise are uncorrelated.
    assert abs(np.corrcoef(residual[:, 0], residual[:, 1])[0, 1]) < 0.15
    quiet = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0)
    np.testing.assert_allclose(quiet.step(quiet.input_lower), quiet.true_measurement(), atol=1e-3)


def test_dropped_frames_are_nan_rows():
    plant = TestbedPlant("diamond_70A", seed=2, dropout_probability=0.1)
    measured = np.array([plant.step(plant.input_lower) for _ in range(600)])
    dropped = np.all(np.isnan(measured), axis=1)
    assert np.array_equal(dropped, np.any(np.isnan(measured), axis=1))  # whole rows only
    assert 0.07 < dropped.mean() < 0.13
    default = TestbedPlant("diamond_70A", seed=2)
    assert default.design.sensor.dropout_probability == 0.01
    with pytest.raises(ValueError, match="sensor_noise_mm"):
        TestbedPlant("diamond_70A", sensor_noise_mm=-1.0)


def test_orientation_noise_is_calibrated_and_drives_the_second_point():
    """The coil's orientation noise is the design's (calibrated on the real records), and the
    second point comes from the measured pose: it shares the position noise, so the fibre
    direction tip - tip2 carries only the orientation noise (~0.13 mrad, not ~28 mrad)."""
    from ssmpc.analysis import orientation_noise_estimate_rad
    from ssmpc.datasets import read_real_npz, real_data_path
    from ssmpc.testbed.characterize import rest_orientation_noise_rad

    plant = TestbedPlant("diamond_70A", seed=3, dropout_probability=0.0)
    directions, positions = [], []
    for _ in range(300):
        z = plant.step(plant.input_lower)
        positions.append(z[:3])
        directions.append(z[:3] - z[3:])
    directions, positions = np.array(directions), np.array(positions)
    spacing = plant.design.geometry.feature_spacing_mm
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), spacing, rtol=1e-9)
    angular = np.std(np.diff(directions[100:], axis=0), axis=0) / np.sqrt(2) / spacing
    sigma = 1e-3 * plant.design.sensor.orientation_noise_mrad
    assert np.max(angular) < 2 * sigma and np.sort(angular)[-2] > 0.5 * sigma
    assert np.std(np.diff(positions[100:, 1])) > 10 * np.max(angular) * spacing  # position noise is larger
    real = orientation_noise_estimate_rad(
        read_real_npz(real_data_path("decays"), channels="pose", resample=False), quantum=1e-4
    )
    simulated = rest_orientation_noise_rad("diamond_70A")
    assert 0.5 < simulated / real < 2.0
    quiet = TestbedPlant("diamond_70A", sensor_noise_mm=0.0).tracker
    assert quiet.orientation_noise_rad == 0.0


def test_orientation_noise_estimator_on_rounded_quaternions():
    from ssmpc.analysis import orientation_noise_rad
    from ssmpc.testbed.tissue import quat_multiply, rotvec_to_quat

    rng = np.random.default_rng(0)
    base = np.array([0.9, 0.1, 0.3, 0.2]) / np.linalg.norm([0.9, 0.1, 0.3, 0.2])
    q = quat_multiply(base, rotvec_to_quat(rng.normal(0.0, 2e-4, (2000, 3))))
    assert orientation_noise_rad(q) == pytest.approx(2e-4, rel=0.1)
    assert orientation_noise_rad(np.round(q, 4), quantum=1e-4) == pytest.approx(2e-4, rel=0.1)
    with pytest.raises(ValueError, match="quaternions"):
        orientation_noise_rad(q[:, :3])
