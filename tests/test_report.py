"""The reproduction report (ssmpc.report) and the results schema, on small synthetic results."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from ssmpc.datasets import Trajectory, write_trajectories
from ssmpc.report import discussion, render_markdown, write_report
from ssmpc.report.figures import plot_error_bars, plot_spot_errors, plot_tracking_error, plot_tracking_path
from ssmpc.report.records import ControllerSummary, ReproduceResults, TrackingFigures, as_results
from ssmpc.results.assemble import evaluate_goals
from ssmpc.results.schema import PAPER, REQUIRED_KEYS, SCHEMA_VERSION, check_results

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIP = ("tip_x", "tip_y", "tip_z")


def fake_log(name: str, error_mm: float, samples: int = 160) -> Trajectory:
    """A closed-loop log with the channels the figures read: a circle and a tip off it by ``error_mm``."""
    t = np.arange(samples) * 0.025
    ref = np.column_stack([np.zeros(samples), 5 * np.cos(np.pi * t), -34 + 5 * np.sin(np.pi * t)])
    tip = ref + np.array([0.0, error_mm, 0.0])
    names = [f"true:{c}" for c in TIP] + [f"ref:{c}" for c in TIP] + ["solve_ms"]
    return Trajectory(
        time=t,
        measurements=np.column_stack([tip, ref, np.full(samples, 0.5)]),
        measurement_names=tuple(names),
        metadata={"name": name, "metrics": {"skipped_samples": 80}},
    )


def fake_results(tmp_path: Path, errors: dict[str, float]) -> dict:
    design = "diamond_70A"
    models, tracking, overall, laser = {}, {}, {}, {}
    paper = {"SSM-MPC": 0.27, "LK-MPC": 0.36, "CC-MPC": 0.58}
    for controller, error in errors.items():
        path = write_trajectories(
            tmp_path / "artifacts" / f"{controller}_tracking.h5", [fake_log("circle_2s", error)]
        )
        series = tmp_path / "artifacts" / f"{controller}_spot.json"
        series.write_text(
            json.dumps(
                {
                    "time_s": [0.0, 0.5, 1.0],
                    "error_mm": [0.1, error, error],
                    "uncompensated_mm": [0.0, 2.0, 3.0],
                }
            )
        )
        models[controller] = {"files": {"tracking": str(path), "model": str(tmp_path / "absent.npz")}}
        tracking[controller] = {
            "circle_2s": {
                "mean_error_mm": error,
                "p95_error_mm": 2 * error,
                "measured_mean_error_mm": error,
                "solve_ms_median": 0.5,
            }
        }
        overall[controller] = {
            "mean_error_mm": error,
            "p95_error_mm": 2 * error,
            "solve_ms_median": 0.5,
            "paper_mean_error_mm": paper[controller],
        }
        laser[controller] = {
            "mean_error_mm": 3 * error,
            "p95_error_mm": 4 * error,
            "max_error_mm": 5 * error,
            "hit_fraction": 1.0,
            "uncompensated_mean_error_mm": 2.0,
            "tip_mean_error_mm": error,
            "series_file": str(series),
        }
    return {
        "schema_version": SCHEMA_VERSION,
        "config": {
            "designs": [design],
            "references": ["circle_2s"],
            "seed": 0,
            "protocol_quick": True,
            "paper": PAPER,  # results carry the paper's figures; the report renders what it is given
        },
        "software": {"python": "3", "numpy": "2", "scipy": "1", "mujoco": "4", "ssmpc": "0.1.0"},
        "tracking": {design: tracking},
        "overall": {design: overall},
        "prediction": {
            design: {
                "ssm": {"mean_error_mm": 0.5, "controller": "SSM-MPC"},
                "koopman": {"mean_error_mm": 0.6, "controller": "LK-MPC"},
            }
        },
        "timing": {
            c: {
                "solve_ms_median": 0.5,
                "solve_ms_p99": 2.0,
                "deadline_misses": 0,
                "steps": 160,
                "deadline_ms": 25.0,
            }
            for c in errors
        },
        "laser_spot": {design: laser},
        "models": {design: models},
        "goals": evaluate_goals({design: overall}),
        "wall_time_s": 12.5,
        "run": {"jobs": 1, "tasks_skipped": [], "tasks_ran": []},
    }


def referenced_images(html: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', html)


def test_report_references_only_valid_pngs(tmp_path) -> None:
    results = fake_results(tmp_path, {"SSM-MPC": 0.15, "LK-MPC": 0.3, "CC-MPC": 1.2})
    check_results(results)
    paths = write_report(results, tmp_path, render=False)
    html = paths["html"].read_text(encoding="utf-8")
    images = referenced_images(html)
    # bars, Fig. 3 tracking, error over time, Fig. 3 prediction is skipped (no model files), spot,
    # the design's spot paths
    assert images == [
        "figures/comparison.png",
        "figures/fig3_tracking.png",
        "figures/tracking_error.png",
        "figures/laser_spot.png",
        "figures/laser_spot_diamond_70A.png",
    ]
    for source in images:
        data = (tmp_path / source).read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 5000
    markdown = paths["markdown"].read_text(encoding="utf-8")
    assert re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown) == images
    assert html.startswith("<!DOCTYPE html>") and html.rstrip().endswith("</html>")
    for text in ("0.27", "0.36", "0.58", "0.40", "0.150", "12.5 s"):
        assert text in markdown
    assert "| diamond_70A | SSM-MPC | 0.150 | 0.27 | 0.300 | 0.50 | 0.450 |" in markdown
    assert "SSM-MPC is best, 50% below LK-MPC" in markdown and "meets the 0.20 mm goal" in markdown
    assert "The manipulator picture could not be rendered" in markdown


def test_discussion_says_where_ssm_does_not_win(tmp_path) -> None:
    results = fake_results(tmp_path, {"SSM-MPC": 0.6, "LK-MPC": 0.4, "CC-MPC": 2.0})
    text = " ".join(discussion(results))
    assert "SSM-MPC does not win here: its error is 1.50 times LK-MPC's" in text
    assert "misses the 0.20 mm goal (0.600 mm)" in text
    assert "CC-MPC is far behind" in text
    # spot errors 1.8 / 1.2 / 6.0 mm against 2.0 mm uncompensated: CC-MPC is worse than doing nothing
    assert "CC-MPC does worse than no compensation" in text
    assert "quick run" in text
    goals = {g["goal"]: g["met"] for g in results["goals"]}
    assert goals == {
        "SSM-MPC mean error on diamond_70A <= 0.20 mm": False,
        "SSM-MPC best of the controllers on diamond_70A": False,
    }


def test_goals_for_other_designs_use_the_0_30_target() -> None:
    overall = {"diamond_90A": {"SSM-MPC": {"mean_error_mm": 0.25}, "LK-MPC": {"mean_error_mm": float("nan")}}}
    goals = evaluate_goals(overall)
    assert goals[0]["target_mm"] == pytest.approx(0.30) and goals[0]["met"]
    assert goals[1]["met"]  # a failed (NaN) competitor does not beat SSM-MPC


def test_check_results_names_what_is_missing(tmp_path) -> None:
    results = fake_results(tmp_path, {"SSM-MPC": 0.2})
    check_results(results)
    broken = dict(results)
    del broken["timing"]
    with pytest.raises(ValueError, match=r"results lack the key\(s\) \['timing'\]"):
        check_results(broken)
    broken = json.loads(json.dumps(results))
    del broken["tracking"]["diamond_70A"]["SSM-MPC"]["circle_2s"]["p95_error_mm"]
    with pytest.raises(
        ValueError, match=r"`tracking\[diamond_70A\]\[SSM-MPC\]\[circle_2s\]` lacks `p95_error_mm`"
    ):
        check_results(broken)
    assert set(REQUIRED_KEYS) <= set(results)


def test_plots_take_an_axes_and_return_fig_and_ax(tmp_path) -> None:
    results = fake_results(tmp_path, {"SSM-MPC": 0.2, "LK-MPC": 0.3})
    fig = Figure()
    ax = fig.add_subplot()
    assert plot_error_bars(as_results(results).overall, ax=ax) == (fig, ax)
    assert len(ax.patches) == 2  # one bar per controller
    fig, ax = plot_tracking_path(fake_log("circle_2s", 0.25), "SSM-MPC")
    assert "0.250 mm" in ax.get_title()
    fig, ax = plot_tracking_error({"SSM-MPC": fake_log("a", 0.1)})
    np.testing.assert_allclose(ax.lines[0].get_ydata(), 0.1, atol=1e-12)
    fig, ax = plot_spot_errors(
        {"SSM-MPC": {"time_s": [0, 1], "error_mm": [1, 2], "uncompensated_mm": [3, 4]}}
    )
    assert [line.get_label() for line in ax.lines] == ["no compensation", "SSM-MPC"]


def test_markdown_tables_have_one_column_per_header() -> None:
    text = render_markdown([("table", ["a", "b"], [["1", "2"], ["3", "4"]])])
    lines = text.strip().splitlines()
    assert lines == ["| a | b |", "|---|---|", "| 1 | 2 |", "| 3 | 4 |"]


def test_prediction_figure_is_drawn_from_the_series_the_results_wrote(tmp_path) -> None:
    """The report plots the held-out prediction the results computed; it loads no model."""
    from ssmpc.models.comparison import PredictionComparison
    from ssmpc.results.assemble import write_prediction_series

    results = fake_results(tmp_path, {"SSM-MPC": 0.15, "LK-MPC": 0.3, "CC-MPC": 1.2})
    t = np.arange(80) * 0.025
    measured = Trajectory(t, np.column_stack([t, np.sin(t), np.cos(t)]), measurement_names=TIP)
    names = ("SSM-MPC", "LK-MPC")
    comparison = PredictionComparison(
        names=names,
        kinds=("ssm", "koopman"),
        measured=(measured,),
        predicted={
            n: (measured.replace(measurements=measured.measurements + k),) for k, n in enumerate(names)
        },
        metrics={},
        per_trajectory={n: ({"mean_error_mm": 0.5 + k},) for k, n in enumerate(names)},
        start_index=0,
        horizon=None,
    )
    series = write_prediction_series(comparison, tmp_path / "cache" / "prediction.h5")
    results["data"] = {"diamond_70A": {"files": {"prediction_series": str(series)}}}
    html = write_report(results, tmp_path, render=False)["html"].read_text(encoding="utf-8")
    images = referenced_images(html)
    assert "figures/fig3_prediction.png" in images
    assert (tmp_path / "figures" / "fig3_prediction.png").read_bytes()[:8] == PNG_SIGNATURE


QUICK_RESULTS = Path(__file__).parent / "data" / "quick_results.json"


def test_a_real_results_json_round_trips_through_the_records() -> None:
    """results.json of a quick reproduce (its folder written as OUT) reads into the frozen records
    and back to the same content and the same text."""
    text = QUICK_RESULTS.read_text(encoding="utf-8")
    results = json.loads(text)
    typed = ReproduceResults.from_dict(results)
    assert typed.to_dict() == results
    assert json.dumps(typed.to_dict(), indent=2) == text
    row = typed.overall["diamond_70A"]["SSM-MPC"]
    assert isinstance(row, ControllerSummary)
    assert row.mean_error_mm == results["overall"]["diamond_70A"]["SSM-MPC"]["mean_error_mm"]
    assert typed.laser_spot["diamond_70A"]["LK-MPC"].predicted.hit_fraction == 1.0
    assert [g.met for g in typed.goals] == [g["met"] for g in results["goals"]]
    with pytest.raises(dataclasses.FrozenInstanceError):
        row.mean_error_mm = 0.0  # type: ignore[misc]


def test_the_records_share_no_state_with_their_caller() -> None:
    """Frozen all the way down: changing the dict they were read from, or the dict they give back,
    does not change a record, and its nested containers refuse writes."""
    results = json.loads(QUICK_RESULTS.read_text(encoding="utf-8"))
    typed = ReproduceResults.from_dict(results)
    before = typed.to_dict()
    results["config"]["designs"].append("elsewhere")
    results["laser_spot"]["diamond_70A"]["SSM-MPC"]["settings"]["r_weight"] = -1.0
    out = typed.to_dict()
    out["software"]["python"] = "changed"
    out["tracking"]["diamond_70A"]["SSM-MPC"]["circle_2s"]["mean_error_mm"] = -1.0
    assert typed.to_dict() == before
    with pytest.raises(TypeError):
        typed.tracking["new"] = {}  # type: ignore[index]
    with pytest.raises(TypeError):
        typed.laser_spot["diamond_70A"]["SSM-MPC"].settings["r_weight"] = 0.0  # type: ignore[index]


def test_records_name_a_key_outside_the_schema() -> None:
    with pytest.raises(ValueError, match=r"TrackingFigures has no field\(s\) \['mean_error'\]"):
        TrackingFigures.from_dict({"mean_error": 1.0})
    with pytest.raises(ValueError, match=r"results have unknown key\(s\) \['extra'\]"):
        ReproduceResults.from_dict({"extra": 1})


def test_the_report_renders_the_records_it_is_given(tmp_path) -> None:
    results = json.loads(QUICK_RESULTS.read_text(encoding="utf-8"))
    typed = write_report(ReproduceResults.from_dict(results), tmp_path / "typed", render=False)
    plain = write_report(results, tmp_path / "plain", render=False)
    markdown = typed["markdown"].read_text(encoding="utf-8")
    assert markdown == plain["markdown"].read_text(encoding="utf-8")
    assert "| diamond_70A | SSM-MPC | 0.753 | 0.27 | 1.259 | 0.18 | 0.080 |" in markdown
    assert "| diamond_70A | ssm | 0.403 | 0.469 | 2.90 |" in markdown


def test_the_records_hold_the_keys_the_results_write() -> None:
    """A figure added to the results' tracking or prediction keys needs its field in the records."""
    from ssmpc.report.records import PredictionFigures
    from ssmpc.results.assemble import PREDICTION_KEYS
    from ssmpc.results.comparison import TRACKING_KEYS

    assert [f.name for f in dataclasses.fields(TrackingFigures)] == list(TRACKING_KEYS)
    assert set(PREDICTION_KEYS) <= {f.name for f in dataclasses.fields(PredictionFigures)}
