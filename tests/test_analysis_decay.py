"""Decay analysis: recovers known damped oscillations, measures the real decays, validates input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.analysis import analyse_decay, plot_decay, summarize_decays
from ssmpc.datasets import Trajectory, read_real_npz
from ssmpc.datasets.real import real_data_path

REAL_DECAYS = real_data_path("decays")


def _synthetic(freq, zeta, amplitude=8.0, angle=0.3, duration=2.0, rate=40.0, noise=0.0, seed=0):
    t = np.arange(0, duration, 1 / rate)
    wn = 2 * np.pi * freq
    s = amplitude * np.exp(-zeta * wn * t) * np.cos(wn * np.sqrt(1 - zeta**2) * t)
    rng = np.random.default_rng(seed)
    pos = np.column_stack([0.01 * s**2, s * np.cos(angle), s * np.sin(angle)])
    return t, pos + rng.normal(0, noise, pos.shape)


@settings(max_examples=25, deadline=None)
@given(freq=st.floats(1.5, 8.0), zeta=st.floats(0.03, 0.25), angle=st.floats(-np.pi, np.pi))
def test_recovers_frequency_and_damping(freq, zeta, angle):
    t, pos = _synthetic(freq, zeta, angle=angle, noise=0.05)
    result = analyse_decay((t, pos), equilibrium=np.zeros(3))
    assert result.first_mode_hz == pytest.approx(freq, rel=0.02)
    assert result.damping_ratio == pytest.approx(zeta, abs=0.01 + 0.05 * zeta)
    assert result.settling_time_s == pytest.approx(np.log(20) / (zeta * 2 * np.pi * freq), rel=0.15)


def test_axial_range_and_initial_deflection():
    t, pos = _synthetic(3.3, 0.09, amplitude=10.0)
    result = analyse_decay((t, pos), equilibrium=np.zeros(3))
    assert result.initial_deflection_mm == pytest.approx(10.0, rel=1e-6)
    assert result.axial_range_mm == pytest.approx(1.0, rel=0.02)  # 0.01 * 10^2


def test_dropped_frames_are_ignored():
    t, pos = _synthetic(3.0, 0.1, noise=0.02)
    pos[::9] = np.nan
    result = analyse_decay(
        Trajectory(t, pos, measurement_names=("tip_x", "tip_y", "tip_z")), equilibrium=np.zeros(3)
    )
    assert result.first_mode_hz == pytest.approx(3.0, rel=0.02)


def test_real_decays_figures():
    analyses = [analyse_decay(d) for d in read_real_npz(REAL_DECAYS)]
    summary = summarize_decays(analyses)
    assert summary["n_decays"] == 10
    assert summary["first_mode_hz"] == pytest.approx(3.19, abs=0.1)
    assert summary["damping_ratio"] == pytest.approx(0.097, abs=0.01)
    assert 1.0 < summary["settling_time_s"] < 2.0
    assert 0.2 < summary["axial_range_mm"] < 0.8


def test_validation_errors():
    t, pos = _synthetic(3.0, 0.1)
    with pytest.raises(ValueError, match="settle_band"):
        analyse_decay((t, pos), settle_band=1.5)
    with pytest.raises(ValueError, match="equilibrium"):
        analyse_decay((t, pos), equilibrium="first")
    with pytest.raises(ValueError, match="at least 12"):
        analyse_decay((t[:5], pos[:5]))
    with pytest.raises(ValueError, match="axial_direction"):
        analyse_decay((t, pos), axial_direction=[0, 0, 0])
    with pytest.raises(ValueError, match="at least one"):
        summarize_decays([])


def test_plot_returns_figure():
    t, pos = _synthetic(3.0, 0.1)
    trajectory = Trajectory(t, pos, measurement_names=("tip_x", "tip_y", "tip_z"))
    fig, ax = plot_decay(trajectory, analyse_decay(trajectory))
    assert "Hz" in ax.get_title() and len(ax.lines) == 3
