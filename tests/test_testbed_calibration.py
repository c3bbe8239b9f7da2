"""Calibration of the default design against the real robot's decays (same analysis code)."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.analysis import analyse_decay, frame_noise_estimate_mm, frame_noise_mm, summarize_decays
from ssmpc.datasets import read_real_npz
from ssmpc.datasets.real import real_data_path
from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.characterize import characterize_design, characterize_real
from ssmpc.testbed.protocols import ProtocolConfig, collect_decays

REAL_DECAYS = real_data_path("decays")


@pytest.fixture(scope="module")
def simulated():
    plant = TestbedPlant("diamond_70A")
    rest, axis = plant.true_measurement()[:3], plant.tip_rotation()[:, 0]
    decays = collect_decays(
        "diamond_70A", seed=0, config=ProtocolConfig(n_decays=4, decay_duration_s=2.5), progress=False
    )
    # released by hand (the default, like the real rig): analysed whole, no release transient
    assert {d.metadata["release"] for d in decays} == {"hand"}
    analyses = [analyse_decay(d, equilibrium=rest, axial_direction=axis, start_s=0.0) for d in decays]
    return decays, analyses, rest


def test_first_mode_and_damping_in_the_calibrated_range(simulated):
    _, analyses, _ = simulated
    summary = summarize_decays(analyses)
    assert summary["first_mode_hz"] == pytest.approx(3.3, abs=0.3)
    assert summary["damping_ratio"] == pytest.approx(0.09, abs=0.02)
    for analysis in analyses:  # every direction, not only the median
        assert 2.9 < analysis.first_mode_hz < 3.7
        assert 0.06 < analysis.damping_ratio < 0.13


def test_settling_and_axial_motion_like_the_real_decays(simulated):
    decays, analyses, rest = simulated
    held = [np.linalg.norm(np.subtract(d.metadata["held_tip_mm"], rest)) for d in decays]
    assert min(held) > 5.0 and max(held) < 15.0  # real records start 6.0-12.5 mm from rest
    for analysis in analyses:
        assert 1.0 < analysis.settling_time_s < 2.2
        assert 0.15 < analysis.axial_range_mm < 3.0
    # real: 0.38-0.82 mm. Known gap: the simulated tip sags 35 mm under gravity, so deflections along
    # gravity swing it along an arc with more axial travel (measured median 0.98 mm, max 2.6 mm)
    assert 0.2 < float(np.median([a.axial_range_mm for a in analyses])) < 1.6


def test_characterize_keys_and_real_side_by_side():
    result = characterize_design("diamond_70A", n_decays=3)
    for key in (
        "first_mode_hz",
        "damping_ratio",
        "settling_time_s",
        "axial_range_mm",
        "gravity_sag_mm",
        "tip_range_mm",
        "realtime_factor",
    ):
        assert np.isfinite(result[key]), key
    assert result["gravity_sag_direction"][2] < -0.9  # sag along gravity (-z)
    assert 30.0 < result["tip_range_mm"] < 90.0
    real = characterize_real(REAL_DECAYS)
    assert "gravity_sag_mm" not in real and real["n_decays"] == 10
    assert abs(result["first_mode_hz"] - real["first_mode_hz"]) < 0.35
    assert abs(result["damping_ratio"] - real["damping_ratio"]) < 0.03
    assert len(result["frame_noise_mm"]) == len(real["frame_noise_mm"]) == 3


def test_tracker_noise_like_the_real_records(simulated):
    """The designs' frame noise (0.02 mm) is on the noisy side of the real Aurora records'
    (measured on their raw frames: 0.005 / 0.010 / 0.012 mm in x / y / z), by the same estimator."""
    decays, _, _ = simulated
    simulated_noise = frame_noise_estimate_mm(decays)
    np.testing.assert_allclose(simulated_noise, 0.02, rtol=0.3)  # measured 0.018-0.021 mm
    real = frame_noise_estimate_mm(read_real_npz(REAL_DECAYS, resample=False))
    np.testing.assert_allclose(real, [0.0045, 0.0100, 0.0122], rtol=0.05)
    assert np.all(simulated_noise > 1.4 * real)


def test_noise_estimator_is_unbiased_on_short_records_and_hardly_sees_the_motion():
    rng = np.random.default_rng(1)
    per_record = [frame_noise_mm(rng.normal(0.0, 0.02, (54, 3))) for _ in range(200)]
    assert np.mean(per_record) == pytest.approx(0.02, rel=0.05)  # 50-frame records, like the real
    t = np.arange(100) / 40.0
    decay = 5.0 * np.exp(-1.9 * t) * np.sin(2 * np.pi * 3.3 * t)  # the first mode at 40 Hz frames
    moving = np.column_stack([np.zeros_like(t), decay, decay])
    estimates = [frame_noise_mm(moving + rng.normal(0.0, 0.01, moving.shape)) for _ in range(50)]
    assert np.median(estimates) == pytest.approx(0.01, rel=0.25)
    # held samples (a 1 kHz log of 40 Hz frames) are dropped before differencing
    held = np.repeat(rng.normal(0.0, 0.02, (400, 3)), 25, axis=0)
    assert frame_noise_mm(held) == pytest.approx(0.02, rel=0.15)
    with pytest.raises(ValueError, match="at least 7 distinct frames"):
        frame_noise_mm(np.zeros((30, 3)))
    with pytest.raises(ValueError, match="`order`"):
        frame_noise_mm(np.zeros((30, 3)), order=0)
