"""ssmpc sweep: spec validation, deterministic points, local vs Dask executors, failures, resume."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.cli.main import main
from ssmpc.sweep import (
    Parameter,
    SweepSpec,
    load_spec,
    plan_points,
    plot_error_vs_parameter,
    point_design,
    population_summary,
    run_sweep,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweep_diamond70_population.toml"


def fake_point(task):
    """A stand-in point function: errors are smooth functions of the parameters and the seed."""
    values = task["values"]
    shore = values.get("material.shore_a", 70.0)
    noise = values.get("sensor.noise_mm", 0.1)
    base = 0.2 + 0.01 * (shore - 60.0) + 2.0 * noise + 0.001 * task["seed"]
    controllers = {}
    for rank, name in enumerate(task["controllers"]):
        mean = base * (1.0 + 0.5 * rank)
        controllers[name] = {
            "mean_error_mm": mean,
            "p95_error_mm": 1.7 * mean,
            "references": {
                ref: {"mean_error_mm": mean, "p95_error_mm": 1.7 * mean} for ref in task["references"]
            },
        }
    return {"design": point_design(task).name, "controllers": controllers}


def failing_point(task):
    """Like :func:`fake_point`, but point index 1 raises."""
    if task["index"] == 1:
        raise RuntimeError(f"solver diverged at {task['id']}")
    return fake_point(task)


def tiny_spec(**changes) -> SweepSpec:
    data = {
        "name": "tiny",
        "samples": 3,
        "seed": 7,
        "seeds": [0, 1],
        "parameters": {"material.shore_a": {"low": 60.0, "high": 80.0}, "sensor.noise_mm": [0.05, 0.1]},
    } | changes
    return SweepSpec.from_dict(data)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


# ------------------------------------------------------------------------------- spec + points
def test_points_are_deterministic_and_stable_when_samples_grow():
    a, b = tiny_spec().point_values(), tiny_spec().point_values()
    assert a == b
    larger = tiny_spec(samples=6).point_values()
    assert larger[:3] == a
    assert tiny_spec(seed=8).point_values() != a
    for values in larger:
        assert 60.0 <= values["material.shore_a"] <= 80.0
        assert values["sensor.noise_mm"] in (0.05, 0.1)
    tasks = plan_points(tiny_spec())
    assert [t["id"] for t in tasks] == [
        "p0000-s0",
        "p0000-s1",
        "p0001-s0",
        "p0001-s1",
        "p0002-s0",
        "p0002-s1",
    ]


def test_grid_is_the_product_of_values_and_designs_take_the_values():
    spec = SweepSpec.from_dict(
        {
            "parameters": {
                "geometry.notch_shape": {"values": ["diamond", "rectangular"]},
                "payload.mass_g": [8.0, 12.0, 16.0],
                "geometry.notch_count": [12, 14],
            }
        }
    )
    assert spec.design_points == 12
    tasks = plan_points(spec)
    assert len(tasks) == 12
    design = point_design(tasks[-1])
    assert design.geometry.notch_shape == "rectangular"
    assert design.payload.mass_g == pytest.approx(16.0, abs=0)
    assert design.geometry.notch_count == 14
    assert design.name == "diamond_70A-p0011-s0"
    assert design.material.shore_a == pytest.approx(70.0, abs=0)  # untouched fields keep the base


def test_spec_round_trips_and_loads_toml_and_json(tmp_path):
    spec = tiny_spec(parameters={"stiffness.factor_y": {"low": 0.1, "high": 0.2, "log": True}})
    assert SweepSpec.from_dict(spec.to_dict()) == spec
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec.to_dict()), encoding="utf-8")
    assert load_spec(path) == spec
    toml = tmp_path / "spec.toml"
    toml.write_text(
        'samples = 2\n[parameters]\n"payload.mass_g" = {low = 5.0, high = 9.0}\n[point]\nduration_s = 4.0\n',
        encoding="utf-8",
    )
    loaded = load_spec(toml)
    assert loaded.samples == 2 and loaded.point.duration_s == pytest.approx(4.0, abs=0)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"samples": 2, "parameters": {"material.shor": {"low": 1, "high": 2}}}, "unknown field `shor`"),
        ({"samples": 2, "parameters": {"materia.shore_a": {"low": 1, "high": 2}}}, "unknown table `materia`"),
        ({"samples": 2, "parameters": {"material.shore_a": {"low": 60, "high": 200}}}, r"material\.shore_a"),
        ({"samples": 2, "parameters": {"material.shore_a": {"low": 80, "high": 60}}}, "low < high"),
        ({"samples": 2, "parameters": {"material.shore_a": {"low": 60, "hi": 70}}}, r"shore_a\.hi"),
        ({"parameters": {"material.shore_a": {"low": 60, "high": 70}}}, "`samples` is required"),
        ({"samples": 0, "parameters": {"payload.mass_g": [1.0]}}, "`samples` must be an integer >= 1"),
        ({"samples": 2, "parameters": {"payload.com_offset_mm": [1.0]}}, "only number and choice"),
        ({"samples": 2, "parameters": {"geometry.notch_shape": {"low": 1, "high": 2}}}, "text field"),
        ({"samples": 2, "parameters": {"geometry.notch_shape": ["diamond", "star"]}}, "notch_shape"),
        (
            {"samples": 2, "parameters": {"geometry.notch_count": {"low": 10.5, "high": 14}}},
            "must be an integer",
        ),
        ({"samples": 2, "parameters": {"geometry.bending_length_mm": [10.0]}}, "bending_length_mm"),
        ({"samples": 2, "parameters": {"reference.amplitude": {"low": 0.2, "high": 1.5}}}, "amplitude"),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "controllers": ["PID"]}, "`controllers`"),
        (
            {"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "references": ["circle_3s"]},
            "`references`",
        ),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "seeds": [0, 0]}, "`seeds`"),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "base_design": "nope"}, "`base_design`"),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "point": {"duration": 3}}, "point.duration"),
        (
            {"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "point": {"tuning_duration_s": -1}},
            "tuning",
        ),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "point": {"grid": {"horizn": [5]}}}, "grid"),
        ({"samples": 2, "parameters": {"payload.mass_g": [1.0]}, "sample": 3}, "unknown key `sample`"),
        ({"samples": 2}, r"\[parameters\]"),
    ],
)
def test_spec_validation_names_the_field(data, match):
    with pytest.raises(ValueError, match=match):
        SweepSpec.from_dict(data)


def test_load_spec_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('samples = 2\n[parameters]\n"payload.mass" = [1.0]\n', encoding="utf-8")
    with pytest.raises(ValueError, match=r"bad\.toml.*payload\.mass"):
        load_spec(bad)
    with pytest.raises(ValueError, match=r"\.toml or \.json"):
        (tmp_path / "spec.yaml").write_text("x", encoding="utf-8")
        load_spec(tmp_path / "spec.yaml")
    with pytest.raises(FileNotFoundError, match="not found"):
        load_spec(tmp_path / "missing.toml")


@settings(max_examples=40, deadline=None)
@given(
    low=st.floats(1.0, 99.0, allow_nan=False),
    width=st.floats(-10.0, 30.0, allow_nan=False),
    log=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_parameter_ranges_validate_and_draw_inside(low, width, log, seed):
    import numpy as np

    high = low + width
    if not high > low:
        with pytest.raises(ValueError, match="low < high"):
            Parameter("material.shore_a", low, high, log=log)
        return
    parameter = Parameter("material.shore_a", low, high, log=log)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        value = parameter.draw(rng)
        assert low - 1e-9 * low <= value <= high + 1e-9 * high
    if high > 99.0:
        with pytest.raises(ValueError, match=r"parameters\.material\.shore_a"):
            SweepSpec((parameter,), samples=1)


@pytest.mark.parametrize(
    ("example", "base"),
    [(EXAMPLE, "diamond_70A"), (EXAMPLE.with_name("sweep_diamond90_population.toml"), "diamond_90A")],
)
def test_example_specs_have_about_fifty_valid_designs(example: Path, base: str):
    spec = load_spec(example)
    assert 40 <= spec.design_points <= 60
    tasks = plan_points(spec)
    names = {point_design(t).name for t in tasks}  # every generated design validates
    assert len(names) == len(tasks)
    assert spec.base_design == base


# ------------------------------------------------------------------------------- executors
@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip(
        "distributed", reason="dask[distributed] is a dependency of ssmpc sweep"
    )
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0"
    )
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_local_and_dask_executors_give_identical_tables(tmp_path, dask_client):
    spec = tiny_spec()
    local = run_sweep(
        spec, tmp_path / "local", executor="local", jobs=2, point_function=fake_point, progress=False
    )
    dask = run_sweep(
        spec,
        tmp_path / "dask",
        executor="dask",
        client=dask_client,
        point_function=fake_point,
        progress=False,
    )
    address = dask_client.scheduler.address  # an existing scheduler, as with --scheduler ADDRESS
    remote = run_sweep(
        spec,
        tmp_path / "remote",
        executor="dask",
        scheduler=address,
        point_function=fake_point,
        progress=False,
    )
    assert remote["run"]["scheduler"] == address
    text_local = (tmp_path / "local" / "sweep.csv").read_text(encoding="utf-8")
    assert text_local == (tmp_path / "dask" / "sweep.csv").read_text(encoding="utf-8")
    assert text_local == (tmp_path / "remote" / "sweep.csv").read_text(encoding="utf-8")
    assert local["rows"] == dask["rows"]
    assert local["summary"] == dask["summary"]
    rows = read_csv(tmp_path / "local" / "sweep.csv")
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    first = rows[0]
    expected = 0.2 + 0.01 * (float(first["material.shore_a"]) - 60) + 2 * float(first["sensor.noise_mm"])
    assert float(first["SSM-MPC.mean_error_mm"]) == pytest.approx(expected, rel=1e-12)
    assert float(first["CC-MPC.p95_error_mm"]) == pytest.approx(1.7 * 2.0 * expected, rel=1e-12)
    summary = local["summary"]["SSM-MPC"]
    values = sorted(float(r["SSM-MPC.mean_error_mm"]) for r in rows)
    assert summary["worst_mm"] == pytest.approx(values[-1], rel=1e-12)
    assert summary["median_mm"] == pytest.approx((values[2] + values[3]) / 2, rel=1e-12)
    assert dask["run"]["executor"] == "dask" and dask["run"]["workers"] == 2
    plots = sorted(p.name for p in (tmp_path / "dask" / "plots").glob("*.png"))
    assert plots == ["error_vs_material_shore_a.png", "error_vs_sensor_noise_mm.png"]
    stored = json.loads((tmp_path / "dask" / "sweep.json").read_text(encoding="utf-8"))
    assert stored["columns"][:7] == [
        "point",
        "index",
        "seed",
        "status",
        "error",
        "material.shore_a",
        "sensor.noise_mm",
    ]


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_failing_point_is_recorded_and_the_sweep_goes_on(tmp_path, executor, dask_client):
    client = dask_client if executor == "dask" else None
    jobs = 1 if executor == "local" else None
    out = run_sweep(
        tiny_spec(),
        tmp_path,
        executor=executor,
        jobs=jobs,
        client=client,
        point_function=failing_point,
        progress=False,
    )
    assert out["run"]["failed"] == ["p0001-s0", "p0001-s1"]
    assert out["failed"]["p0001-s0"] == "RuntimeError: solver diverged at p0001-s0"
    rows = read_csv(tmp_path / "sweep.csv")
    statuses = {r["point"]: r["status"] for r in rows}
    assert statuses == {
        "p0000-s0": "ok",
        "p0000-s1": "ok",
        "p0001-s0": "failed",
        "p0001-s1": "failed",
        "p0002-s0": "ok",
        "p0002-s1": "ok",
    }
    failed = next(r for r in rows if r["point"] == "p0001-s1")
    assert failed["error"] == "RuntimeError: solver diverged at p0001-s1"
    assert failed["SSM-MPC.mean_error_mm"] == ""
    assert failed["material.shore_a"] != ""  # the parameters stay beside the failure
    record = json.loads((tmp_path / "points" / "p0001-s1.json").read_text(encoding="utf-8"))
    assert record["status"] == "failed" and "solver diverged" in record["traceback"]
    assert out["summary"]["SSM-MPC"]["points"] == 4


def test_resume_skips_finished_points_and_reruns_failed_or_changed(tmp_path, dask_client):
    spec = tiny_spec()
    first = run_sweep(
        spec, tmp_path, executor="dask", client=dask_client, point_function=failing_point, progress=False
    )
    assert len(first["run"]["ran"]) == 6
    table = (tmp_path / "sweep.csv").read_text(encoding="utf-8")
    again = run_sweep(
        spec, tmp_path, executor="dask", client=dask_client, point_function=fake_point, progress=False
    )
    # fake_point has another name than failing_point: its key differs, so everything reruns
    assert sorted(again["run"]["ran"]) == sorted(t["id"] for t in plan_points(spec))
    third = run_sweep(
        spec, tmp_path, executor="dask", client=dask_client, point_function=fake_point, progress=False
    )
    assert third["run"]["ran"] == [] and len(third["run"]["skipped"]) == 6
    assert third["rows"] == again["rows"]
    assert (tmp_path / "sweep.csv").read_text(encoding="utf-8") != table  # the failures are gone
    grown = run_sweep(
        tiny_spec(samples=4), tmp_path, executor="local", jobs=1, point_function=fake_point, progress=False
    )
    assert sorted(grown["run"]["ran"]) == ["p0003-s0", "p0003-s1"]
    assert grown["rows"][:6] == third["rows"]
    changed = SweepSpec.from_dict(tiny_spec().to_dict() | {"point": {"duration_s": 4.0}})
    rerun = run_sweep(changed, tmp_path, executor="local", jobs=1, point_function=fake_point, progress=False)
    assert len(rerun["run"]["ran"]) == 6  # another configuration: recomputed


def test_failed_points_are_retried_on_resume(tmp_path):
    spec = tiny_spec(samples=2, seeds=[0])
    first = run_sweep(spec, tmp_path, executor="local", jobs=1, point_function=failing_point, progress=False)
    assert first["run"]["failed"] == ["p0001-s0"]
    second = run_sweep(spec, tmp_path, executor="local", jobs=1, point_function=failing_point, progress=False)
    assert second["run"]["ran"] == ["p0001-s0"] and second["run"]["skipped"] == ["p0000-s0"]


def test_a_code_change_reruns_points_unless_keep_finished(tmp_path, monkeypatch):
    import ssmpc.results.reproduce as reproduce

    spec = tiny_spec(samples=2, seeds=[0])
    run = {"executor": "local", "jobs": 1, "point_function": fake_point, "progress": False}
    first = run_sweep(spec, tmp_path, **run)
    record = json.loads((tmp_path / "points" / "p0000-s0.json").read_text(encoding="utf-8"))
    assert record["code"] == reproduce.code_fingerprint() and "task_key" in record
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda: "another-code")
    kept = run_sweep(spec, tmp_path, keep_finished=True, **run)
    assert kept["run"]["ran"] == [] and kept["run"]["stale"] == ["p0000-s0", "p0001-s0"]
    assert kept["rows"] == first["rows"]
    changed = SweepSpec.from_dict(spec.to_dict() | {"point": {"duration_s": 4.0}})
    other_task = run_sweep(changed, tmp_path / "other", keep_finished=True, **run)
    assert len(other_task["run"]["ran"]) == 2  # nothing to keep in a fresh folder
    moved = run_sweep(changed, tmp_path, keep_finished=True, **run)
    assert sorted(moved["run"]["ran"]) == ["p0000-s0", "p0001-s0"]  # another task: never kept
    rerun = run_sweep(spec, tmp_path, **run)
    assert sorted(rerun["run"]["ran"]) == ["p0000-s0", "p0001-s0"] and rerun["run"]["stale"] == []
    # another fitting default (e.g. the former default SSM's input path): never kept
    import ssmpc.models.defaults as defaults

    protocol = defaults.fitting_protocol()
    monkeypatch.setattr(defaults, "fitting_protocol", lambda: protocol | {"input_paths": {}})
    former = run_sweep(spec, tmp_path, keep_finished=True, **run)
    assert sorted(former["run"]["ran"]) == ["p0000-s0", "p0001-s0"] and former["run"]["stale"] == []
    # a record from before the task keys were recorded: rerun, its fitting defaults are unknown
    legacy = json.loads((tmp_path / "points" / "p0001-s0.json").read_text(encoding="utf-8"))
    del legacy["task_key"]
    legacy["key"] = "0000000000000000"
    (tmp_path / "points" / "p0001-s0.json").write_text(json.dumps(legacy), encoding="utf-8")
    again = run_sweep(spec, tmp_path, keep_finished=True, **run)
    assert again["run"]["stale"] == [] and again["run"]["ran"] == ["p0001-s0"]
    with pytest.raises(ValueError, match="`keep_finished` must be True or False"):
        run_sweep(spec, tmp_path, keep_finished="yes", **run)


def test_population_summary_compares_controllers_point_by_point():
    spec = tiny_spec()
    a, b, c = spec.controllers
    errors = [  # per point: the three controllers' mean errors; nan = the point failed for it
        (0.20, 0.10, 0.40),  # a within 2x, not 1.5x; b best
        (0.29, 0.25, 0.20),  # a within 1.5x; c best
        (0.60, 0.70, 0.95),  # a best, above 0.5 mm for all
        (0.10, math.nan, 0.12),  # not compared (b failed); counts in a's median and above
    ]
    rows = [
        {"point": f"p{i}"} | {f"{n}.mean_error_mm": e for n, e in zip((a, b, c), point, strict=True)}
        for i, point in enumerate(errors)
    ]
    summary = population_summary(spec, rows)
    assert [summary[n]["compared"] for n in (a, b, c)] == [3, 3, 3]
    assert [summary[n]["best_at"] for n in (a, b, c)] == [1, 1, 1]
    assert [summary[n]["within_best"] for n in (a, b, c)] == [2, 3, 1]
    assert [summary[n]["above_mm"] for n in (a, b, c)] == [1, 1, 1]
    assert summary[a]["points"] == 4 and summary[b]["points"] == 3
    assert summary[a]["median_mm"] == pytest.approx(0.245)
    assert population_summary(spec, rows, within=2.0)[a]["within_best"] == 3


def test_run_sweep_rejects_bad_options(tmp_path):
    spec = tiny_spec()
    with pytest.raises(ValueError, match="`executor` must be one of"):
        run_sweep(spec, tmp_path, executor="slurm", point_function=fake_point)
    with pytest.raises(ValueError, match="`jobs`"):
        run_sweep(spec, tmp_path, jobs=0, point_function=fake_point)
    with pytest.raises(ValueError, match="`scheduler` needs executor 'dask'"):
        run_sweep(spec, tmp_path, scheduler="tcp://127.0.0.1:1", point_function=fake_point)
    with pytest.raises(ValueError, match="`point_function`"):
        run_sweep(spec, tmp_path, point_function="no_colon")
    with pytest.raises(TypeError, match="`spec` must be a SweepSpec"):
        run_sweep({"samples": 1}, tmp_path)


def test_plot_error_vs_parameter_returns_figure_and_axes():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [
        {"geometry.notch_shape": "diamond", "SSM-MPC.mean_error_mm": 0.5, "LK-MPC.mean_error_mm": 0.7},
        {
            "geometry.notch_shape": "rectangular",
            "SSM-MPC.mean_error_mm": 0.6,
            "LK-MPC.mean_error_mm": math.nan,
        },
    ]
    fig, ax = plt.subplots()
    out_fig, out_ax = plot_error_vs_parameter(rows, "geometry.notch_shape", ["SSM-MPC", "LK-MPC"], ax=ax)
    assert out_fig is fig and out_ax is ax
    assert [t.get_text() for t in ax.get_xticklabels()] == ["diamond", "rectangular"]
    assert [len(c.get_offsets()) for c in ax.collections] == [2, 1]  # the NaN point is left out
    plt.close(fig)


# ------------------------------------------------------------------------------- CLI
def test_cli_sweep_json_and_errors(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(tiny_spec(samples=2, seeds=[0]).to_dict()), encoding="utf-8")
    out = tmp_path / "out"
    code = main(
        [
            "sweep",
            "--spec",
            str(spec),
            "--out",
            str(out),
            "--jobs",
            "1",
            "--json",
            "--point-function",
            f"{__name__}:fake_point",
        ]
    )
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    from ssmpc.cli.sweep_commands import JSON_KEYS

    assert list(printed) == list(JSON_KEYS)
    assert printed["points"] == 2 and printed["failed"] == {} and len(printed["ran"]) == 2
    assert Path(printed["table_csv"]).exists() and len(printed["plots"]) == 2
    assert main(["sweep", "--spec", str(spec), "--out", str(out), "--scheduler", "tcp://x:1"]) == 2
    assert "--scheduler needs --executor dask" in capsys.readouterr().err
    assert main(["sweep", "--spec", str(tmp_path / "nope.toml"), "--out", str(out)]) == 2
    assert "sweep spec not found" in capsys.readouterr().err


def test_cli_dask_executor_starts_its_own_local_cluster(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(tiny_spec(samples=2, seeds=[0]).to_dict()), encoding="utf-8")
    args = ["sweep", "--spec", str(spec), "--out", str(tmp_path / "out"), "--executor", "dask", "--jobs", "1"]
    assert main([*args, "--json", "--point-function", f"{__name__}:failing_point", "--no-plots"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["executor"] == "dask" and printed["scheduler"].startswith("tcp://")
    assert printed["failed"] == {"p0001-s0": "RuntimeError: solver diverged at p0001-s0"}
    assert printed["plots"] == []
    args[args.index("dask")] = "local"  # resume on the other executor: the keys do not depend on it
    assert main([*args, "--point-function", f"{__name__}:failing_point"]) == 0  # text output
    text = capsys.readouterr().out
    assert "1 point(s) run, 1 from DIR, 1 failed" in text
    assert "failed: p0001-s0: RuntimeError: solver diverged" in text


@pytest.mark.slow
def test_real_points_are_identical_on_both_executors(tmp_path, dask_client):
    """The real pipeline (collect, fit, tune, track) on one point, local process vs Dask worker."""
    spec = SweepSpec.from_dict(
        {
            "controllers": ["LK-MPC", "CC-MPC"],
            "parameters": {"payload.mass_g": [10.0], "reference.amplitude": [0.3]},
            "point": {
                "protocol_quick": True,
                "duration_s": 4.0,
                "tuning_duration_s": 2.0,
                "grid": {"horizon": [10], "r_weight": [1.0]},
            },
        }
    )
    local = run_sweep(spec, tmp_path / "local", executor="local", jobs=1, progress=False)
    dask = run_sweep(spec, tmp_path / "dask", executor="dask", client=dask_client, progress=False)
    assert local["failed"] == {} and dask["failed"] == {}
    assert (tmp_path / "local" / "sweep.csv").read_text() == (tmp_path / "dask" / "sweep.csv").read_text()
    row = local["rows"][0]
    for controller in ("LK-MPC", "CC-MPC"):
        assert 0.0 < row[f"{controller}.mean_error_mm"] < 3.0
        assert row[f"{controller}.mean_error_mm"] <= row[f"{controller}.p95_error_mm"]
        assert 0.0 <= row[f"{controller}.saturated_fraction"] <= 1.0
    record = json.loads((tmp_path / "dask" / "points" / "p0000-s0.json").read_text())
    for entry in record["result"]["controllers"].values():  # what a failing point is diagnosed by
        assert entry["model"]["n_state"] >= 1 and "input_delay" in entry["input_path"]
    assert record["result"]["design"] == "diamond_70A-p0000-s0"


def _diagnose_module():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "diagnose_sweep_point.py"
    spec = importlib.util.spec_from_file_location("diagnose_sweep_point", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_diagnosis_separates_a_steady_offset_from_a_lag():
    """A tip that follows a circle 2 samples late and 1 mm high: the offset, the offset-free error
    and the best shift say so."""
    import numpy as np

    from ssmpc.datasets import Trajectory

    diagnose = _diagnose_module()
    t = np.arange(200) * 0.025
    ref = np.column_stack([np.full_like(t, 100.0), 5 * np.cos(np.pi * t), 5 * np.sin(np.pi * t)])
    true = np.roll(ref, 2, axis=0) + [0.0, 0.0, 1.0]
    names = [f"{p}:{a}" for p in ("true", "ref") for a in diagnose.TIP]
    log = Trajectory(time=t, measurements=np.hstack([true, ref]), measurement_names=names)
    parts = diagnose.error_parts(log, skip=40)  # two whole periods
    assert parts["offset_mm"]["tip_z"] == pytest.approx(1.0, abs=0.02)
    assert abs(parts["offset_mm"]["tip_y"]) < 0.1
    assert parts["best_shift_samples"] == -2
    lag_only = 5 * np.pi * 2 * 0.025  # 2 samples along a 5 mm circle at 0.5 Hz
    assert parts["offset_free_error_mm"] == pytest.approx(lag_only, rel=0.01)
    assert parts["best_shift_error_mm"] < 0.05  # offset removed and shifted back: nothing left
    whole = slice(0, 160)  # two periods
    size = diagnose.reference_size(
        Trajectory(time=t[whole], measurements=ref[whole], measurement_names=list(diagnose.TIP))
    )
    assert size["radius_mm"] == pytest.approx(5.0, rel=1e-6)
    assert size["axial_excursion_mm"] == pytest.approx(0.0)


def test_diagnosis_rejects_a_point_that_is_not_in_the_spec():
    diagnose = _diagnose_module()
    spec = Path(__file__).resolve().parents[1] / "examples" / "sweep_diamond90_population.toml"
    with pytest.raises(SystemExit, match="p0999-s0.*is not in"):
        diagnose.main(["--spec", str(spec), "--point", "p0999"])
    with pytest.raises(SystemExit, match="unknown.*XX-MPC"):
        diagnose.main(["--spec", str(spec), "--point", "p0001", "--controllers", "XX-MPC"])
