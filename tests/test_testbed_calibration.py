"""Calibration of the default design against the real robot's decays (same analysis code)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmpc.analysis import analyse_decay, summarize_decays
from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.characterize import characterize_design, characterize_real
from ssmpc.testbed.protocols import ProtocolConfig, collect_decays

REAL_DECAYS = Path("/work/shared/data/sorolaser_real/decays.npz")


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
    if REAL_DECAYS.exists():
        real = characterize_real(REAL_DECAYS)
        assert "gravity_sag_mm" not in real and real["n_decays"] == 10
        assert abs(result["first_mode_hz"] - real["first_mode_hz"]) < 0.35
        assert abs(result["damping_ratio"] - real["damping_ratio"]) < 0.03
