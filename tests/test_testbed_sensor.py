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
        sensor={"latency_s": 0.05, "noise_mm": 0.0, "dropout_probability": 0.0}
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
