"""``ssmpc reproduce`` end to end: --quick through the CLI, the cache, --jobs independence, the full run."""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest

from ssmpc.cli.main import main
from ssmpc.report.records import ReproduceResults
from ssmpc.results.reproduce import ReproduceConfig, run_reproduce
from ssmpc.results.schema import SCHEMA_VERSION, check_results

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_report_images_are_pngs(out: Path, expected: set[str]) -> None:
    html = (out / "report.html").read_text(encoding="utf-8")
    images = re.findall(r'<img src="([^"]+)"', html)
    assert expected <= {Path(i).stem for i in images}
    for source in images:
        path = out / source
        assert path.is_file(), source
        assert path.read_bytes()[:8] == PNG_SIGNATURE, source


def figures_only(results: dict) -> dict:
    """What must not depend on --jobs or the cache: everything but wall-clock times."""
    keep = {}
    for design, controllers in results["tracking"].items():
        for controller, refs in controllers.items():
            for ref, v in refs.items():
                keep[f"tracking/{design}/{controller}/{ref}"] = (
                    v["mean_error_mm"],
                    v["p95_error_mm"],
                    v["measured_mean_error_mm"],
                    v["bound_violations"],
                )
    for section in ("prediction", "laser_spot"):
        for design, entries in results[section].items():
            for name, v in entries.items():
                keep[f"{section}/{design}/{name}"] = v["mean_error_mm"]
    for design, controllers in results["models"].items():
        for controller, v in controllers.items():
            keep[f"settings/{design}/{controller}"] = json.dumps(v["settings"], sort_keys=True)
    return keep


@pytest.mark.slow
def test_quick_end_to_end_through_the_cli_and_resume(tmp_path, capsys) -> None:
    out = tmp_path / "quick"
    started = time.perf_counter()
    assert main(["reproduce", "--out", str(out), "--quick", "--json"]) == 0
    elapsed = time.perf_counter() - started
    summary = json.loads(capsys.readouterr().out)
    assert elapsed < 120.0  # the --quick budget on the 2-core machine
    assert {"results", "report_html", "report_md", "wall_time_s", "overall", "goals"} <= set(summary)
    assert len(summary["tasks_ran"]) == 4 and summary["tasks_skipped"] == []
    text = (out / "results.json").read_text(encoding="utf-8")
    results = json.loads(text)
    check_results(results)
    # the frozen records the report receives hold all of it
    assert json.dumps(ReproduceResults.from_dict(results).to_dict(), indent=2) == text
    assert results["schema_version"] == SCHEMA_VERSION
    assert set(results["software"]) >= {"python", "numpy", "scipy", "mujoco", "ssmpc"}
    assert results["config"]["designs"] == ["diamond_70A"] and results["config"]["protocol_quick"] is True
    controllers = ("SSM-MPC", "LK-MPC", "CC-MPC")
    for controller in controllers:
        figures = results["tracking"]["diamond_70A"][controller]["circle_2s"]
        assert 0.0 < figures["mean_error_mm"] <= figures["p95_error_mm"] < 20.0
        assert results["timing"][controller]["solve_ms_median"] > 0.0
        spot = results["laser_spot"]["diamond_70A"][controller]
        assert 0.0 < spot["mean_error_mm"] < 30.0 and spot["hit_fraction"] > 0.5
    for kind in ("ssm", "koopman", "cc"):
        assert 0.0 < results["prediction"]["diamond_70A"][kind]["mean_error_mm"] < 10.0
    assert 0.0 < results["wall_time_s"] < 120.0
    assert_report_images_are_pngs(
        out,
        {"comparison", "fig3_tracking", "fig3_prediction", "fig4_diamond_70A", "manipulator", "laser_spot"},
    )
    markdown = (out / "report.md").read_text(encoding="utf-8")
    assert "| diamond_70A | SSM-MPC |" in markdown and "0.27" in markdown and "## Discussion" in markdown
    # resume: a rerun takes every task from the cache and gives the same figures
    started = time.perf_counter()
    assert main(["reproduce", "--out", str(out), "--quick", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["tasks_ran"] == [] and len(again["tasks_skipped"]) == 4
    assert time.perf_counter() - started < 30.0
    rerun = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert figures_only(rerun) == figures_only(results)


@pytest.mark.slow
def test_results_do_not_depend_on_jobs(tmp_path) -> None:
    config = ReproduceConfig.quick(
        controllers=("SSM-MPC", "CC-MPC"),
        duration_s=3.0,
        tuning_duration_s=2.0,
        spot_duration_s=3.0,
        grid={"horizon": (10,), "r_weight": (0.3, 1.0)},
    )
    one = run_reproduce(config, tmp_path / "one", jobs=1, progress=False, report=False)
    two = run_reproduce(config, tmp_path / "two", jobs=2, progress=False, report=False)
    assert two["run"]["jobs"] == 2 and len(two["run"]["tasks_ran"]) == 3
    assert figures_only(one) == figures_only(two)


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("SSMPC_FULL_REPRODUCE"),
    reason="the full reproduction takes several minutes: set SSMPC_FULL_REPRODUCE=1 to run it",
)
def test_full_reproduction_within_ten_minutes(tmp_path) -> None:
    started = time.perf_counter()
    results = run_reproduce(ReproduceConfig(), tmp_path / "full", jobs=2, progress=False)
    assert time.perf_counter() - started < 600.0
    check_results(results)
    assert set(results["tracking"]) == {"diamond_70A", "rectangular_70A", "diamond_90A"}
    assert all(len(refs) == 6 for c in results["tracking"].values() for refs in c.values())
    assert_report_images_are_pngs(
        tmp_path / "full", {"fig4_diamond_70A", "fig4_rectangular_70A", "fig4_diamond_90A", "manipulator"}
    )
