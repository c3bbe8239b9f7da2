"""Intervals over seeds and paired differences (ssmpc.results.seeds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from ssmpc.results.seeds import interval, paired_difference, seed_summary, verdict


def test_interval_is_students_t_over_the_finite_values() -> None:
    values = [0.20, 0.25, 0.18, 0.22, 0.30]
    result = interval([*values, float("nan"), None])
    half = stats.t.ppf(0.975, 4) * np.std(values, ddof=1) / math.sqrt(5)
    assert result["n"] == 5 and result["mean"] == pytest.approx(np.mean(values))
    assert (result["low"], result["high"]) == pytest.approx((np.mean(values) - half, np.mean(values) + half))
    one = interval([0.3])
    assert one["mean"] == 0.3 and math.isnan(one["low"]) and math.isnan(one["high"])
    assert math.isnan(interval([])["mean"])


def test_paired_differences_remove_what_the_seeds_share() -> None:
    """Two controllers whose errors move together with the seed: unpaired intervals overlap, the
    paired difference is clearly negative."""
    shared = np.array([0.1, 0.4, 0.2, 0.6, 0.3])
    first, second = shared, shared + 0.02 + np.array([0.001, -0.001, 0.002, 0.0, -0.002])
    a, b = interval(first), interval(second)
    assert a["high"] > b["low"]  # not separable unpaired
    difference = paired_difference(first, second)
    assert difference["high"] < 0 and difference["mean"] == pytest.approx(-0.02)
    assert verdict(difference, "A", "B") == "A better than B at 95 %"
    assert verdict(paired_difference(second, first), "A", "B") == "A worse than B at 95 %"
    assert verdict(paired_difference([0.1, 0.3, 0.2], [0.2, 0.1, 0.2]), "A", "B") == (
        "A and B not distinguishable at 95 %"
    )
    assert verdict(paired_difference([0.1], [0.2]), "A", "B") == "A vs B: too few seeds for an interval"
    # a seed where one side failed drops out of the pairing
    assert paired_difference([0.1, float("nan"), 0.3], [0.2, 0.2, 0.4])["n"] == 2
    with pytest.raises(ValueError):
        paired_difference([0.1, 0.2], [0.1])


def test_seed_summary_per_design_controller_and_reference() -> None:
    def record(base: float) -> dict:
        return {
            "tracking": {"circle_2s": {"mean_error_mm": base}, "figure8_2s": {"mean_error_mm": 2 * base}},
            "laser_spot": {"mean_error_mm": 10 * base},
        }

    per_seed = {
        seed: {"d": {"SSM-MPC": record(0.1 + 0.01 * seed), "CC-MPC": record(0.3), "LK-MPC": record(0.1)}}
        for seed in (0, 1, 2)
    }
    per_seed[2]["d"]["LK-MPC"]["tracking"]["circle_2s"]["mean_error_mm"] = None  # a failed run
    summary = seed_summary(per_seed)["designs"]["d"]
    ssm = summary["controllers"]["SSM-MPC"]
    assert ssm["mean_error_mm"]["values"] == pytest.approx([0.15, 0.165, 0.18])
    assert ssm["references"]["figure8_2s"]["mean"] == pytest.approx(0.22)
    assert ssm["laser_spot_mm"]["mean"] == pytest.approx(1.1)
    # a reference that failed makes that seed's overall mean NaN, not a mean over fewer references
    assert summary["controllers"]["LK-MPC"]["mean_error_mm"]["n"] == 2
    cc = summary["differences"]["SSM-MPC - CC-MPC"]
    assert cc["verdict"] == "SSM-MPC better than CC-MPC at 95 %"
    assert set(cc["references"]) == {"circle_2s", "figure8_2s"}
    assert summary["differences"]["SSM-MPC - LK-MPC"]["mean_error_mm"]["n"] == 2


def test_the_report_shows_intervals_and_verdicts() -> None:
    from ssmpc.report.sections import seed_blocks
    from ssmpc.report.writer import render_markdown

    per_seed = {
        seed: {
            "d": {
                "SSM-MPC": {"tracking": {"c": {"mean_error_mm": 0.1 + 0.01 * seed}}, "laser_spot": {}},
                "LK-MPC": {"tracking": {"c": {"mean_error_mm": 0.2 + 0.012 * seed}}, "laser_spot": {}},
            }
        }
        for seed in (0, 1, 2)
    }
    text = render_markdown(seed_blocks(seed_summary(per_seed)))
    assert "## Over 3 seeds" in text
    assert "| d | SSM-MPC | 0.110 [0.085, 0.135] |" in text
    assert "SSM-MPC better than LK-MPC at 95 %" in text
