"""``ssmpc reproduce`` pieces: configuration, task keys, the cache, the laser-spot plant, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.cli.main import main
from ssmpc.results import reproduce
from ssmpc.results.reproduce import ReproduceConfig, plan_tasks, run_tasks, task_key


# --------------------------------------------------------------------------- configuration
def test_defaults_are_the_paper_run_and_quick_is_small() -> None:
    full = ReproduceConfig()
    assert full.designs == ("diamond_70A", "rectangular_70A", "diamond_90A")
    assert len(full.references) == 6 and set(full.controllers) == {"SSM-MPC", "LK-MPC", "CC-MPC"}
    quick = ReproduceConfig.quick()
    assert quick.designs == ("diamond_70A",) and len(quick.references) == 1 and quick.protocol_quick
    assert quick.duration_s == pytest.approx(5.0) and quick.spot_duration_s < full.spot_duration_s
    assert ReproduceConfig.quick(seed=3).seed == 3


def test_to_dict_from_dict_round_trip_is_json() -> None:
    config = ReproduceConfig.quick(seed=7)
    text = json.dumps(config.to_dict())
    assert ReproduceConfig.from_dict(json.loads(text)) == config
    with pytest.raises(ValueError, match=r"unknown reproduce setting\(s\) \['sed'\]"):
        ReproduceConfig.from_dict({"sed": 1})


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"designs": ()}, r"`designs` must be a non-empty list of names; received \(\)"),
        ({"designs": "diamond_70A"}, r"`designs` must be a non-empty list"),
        ({"references": ("circle_3s",)}, r"`references` must be some of .*; received 'circle_3s'"),
        ({"controllers": ("NN-MPC",)}, r"`controllers` must be some of .*; received 'NN-MPC'"),
        ({"references": ("circle_2s", "circle_2s")}, r"`references` must not repeat a name"),
        ({"seed": -1}, r"`seed` must be an integer >= 0; received -1"),
        ({"duration_s": 0.0}, r"`duration_s` must be a positive number of seconds; received 0.0"),
        ({"spot_duration_s": 1.5}, r"`spot_duration_s` must be > 2 s; received 1.5"),
        ({"grid": {"horizn": (10,)}}, r"unknown tuning parameter\(s\) \['horizn'\]"),
        ({"heldout_runs": 0}, r"`heldout_runs` must be an integer >= 1; received 0"),
        ({"seeds": 0}, r"`seeds` must be an integer >= 1; received 0"),
        ({"seeds": True}, r"`seeds` must be an integer >= 1; received True"),
        ({"model_settings": {"nn": {}}}, r"`model_settings` kinds must be some of .*; received 'nn'"),
        ({"model_settings": {"ssm": {"linear_refit": "x"}}}, r"`model_settings\['ssm'\]`: `linear_refit`"),
        ({"model_settings": {"ssm": {"nope": 1}}}, r"`model_settings\['ssm'\]`: .*nope"),
        (  # the SSM's former own lag: now the shared input path's
            {"model_settings": {"ssm": {"input_lag": 0.1}}},
            r"`model_settings\['ssm'\]`: unknown hyper-parameter\(s\) \['input_lag'\]; expected some of",
        ),
    ],
)
def test_bad_settings_name_the_field(changes, message) -> None:
    with pytest.raises(ValueError, match=message):
        ReproduceConfig(**changes)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(-50, 10**6),
    duration=st.one_of(st.floats(-5.0, 50.0), st.just(float("nan")), st.just(float("inf"))),
)
def test_seed_and_duration_are_validated(seed: int, duration: float) -> None:
    good = seed >= 0 and np.isfinite(duration) and duration > 0
    if good:
        config = ReproduceConfig(seed=seed, duration_s=duration)
        assert config.seed == seed and config.duration_s == pytest.approx(duration)
    else:
        with pytest.raises(ValueError, match="`seed`|`duration_s`"):
            ReproduceConfig(seed=seed, duration_s=duration)


# --------------------------------------------------------------------------- tasks and keys
def test_tasks_have_stable_keys_that_follow_the_configuration() -> None:
    tasks = plan_tasks(ReproduceConfig())
    assert [t.kind for t in tasks].count("collect") == 3 and [t.kind for t in tasks].count("control") == 9
    assert [t.key for t in tasks] == [t.key for t in plan_tasks(ReproduceConfig())]
    assert len({t.key for t in tasks}) == len(tasks)
    collect = {t.design: t.key for t in tasks if t.kind == "collect"}
    for task in tasks:
        if task.kind == "control":
            assert task.depends == (collect[task.design],) and task.params["data_key"] == task.depends[0]
    # a changed seed changes every key; a changed reference list only the control tasks
    reseeded = {t.name: t.key for t in plan_tasks(ReproduceConfig(seed=1))}
    assert all(reseeded[t.name] != t.key for t in tasks)
    fewer = {t.name: t.key for t in plan_tasks(ReproduceConfig(references=("circle_2s",)))}
    for task in tasks:
        assert (fewer[task.name] == task.key) == (task.kind == "collect")
    assert task_key({"a": 1, "b": 2}) == task_key({"b": 2, "a": 1}) != task_key({"a": 1, "b": 3})
    # and the decay release changes the collect tasks (and, through data_key, every control task)
    cables = {t.name: t.key for t in plan_tasks(ReproduceConfig(decay_release="cables"))}
    assert all(cables[t.name] != t.key for t in tasks)
    with pytest.raises(ValueError, match="decay_release"):
        ReproduceConfig(decay_release="feet")
    # model settings change the control tasks of that kind only, and add to the shared configs
    refit = ReproduceConfig(model_settings={"ssm": {"linear_refit": "cv"}})
    assert refit.model_config("ssm") == {"reference_encoder": "embedding", "linear_refit": "cv"}
    changed = {t.name: t.key for t in plan_tasks(refit)}
    for task in tasks:
        assert (changed[task.name] != task.key) == (task.controller == "SSM-MPC")
    assert ReproduceConfig.from_dict(json.loads(json.dumps(refit.to_dict()))) == refit


def test_more_seeds_add_tasks_and_keep_the_base_seed_tasks() -> None:
    one = plan_tasks(ReproduceConfig(seed=3))
    three = plan_tasks(ReproduceConfig(seed=3, seeds=3))
    assert len(three) == 3 * len(one)
    assert [(t.name, t.key) for t in three[: len(one)]] == [(t.name, t.key) for t in one]  # same cache
    extra = three[len(one) :]
    assert {t.params["seed"] for t in extra} == {4, 5}
    assert len({t.name for t in three}) == len(three) and len({t.key for t in three}) == len(three)
    for task in extra:
        assert task.design == f"{task.params['design']}__seed{task.params['seed']}" == task.params["label"]
        if task.kind == "control":
            assert task.params["spot_seed"] == task.params["seed"] + reproduce.SPOT_SEED_OFFSET
            collect = next(t for t in extra if t.kind == "collect" and t.design == task.design)
            assert task.depends == (collect.key,)


def test_reproduce_with_seeds_summarises_every_seed(tmp_path, monkeypatch) -> None:
    """The runners are faked: seed s gives SSM 0.1 + 0.01 s and LK 0.2 + 0.01 s on every reference."""

    def collect(params, out_dir):
        return {"design": params["design"], "files": {"heldout": "none"}, "counts": {}}

    def control(params, out_dir):
        base = {"SSM-MPC": 0.1, "LK-MPC": 0.2}[params["controller"]] + 0.01 * params["seed"]
        tracking = {ref: {"mean_error_mm": base} for ref in params["references"]}
        return {"tracking": tracking, "laser_spot": {"mean_error_mm": 2 * base}}

    captured = {}

    def assemble(config, tasks, records, out):
        captured["tasks"] = tasks
        return {"wall_time_s": 0.0}

    monkeypatch.setitem(reproduce._RUNNERS, "collect", collect)
    monkeypatch.setitem(reproduce._RUNNERS, "control", control)
    monkeypatch.setattr("ssmpc.results.assemble.assemble_results", assemble)
    config = ReproduceConfig.quick(controllers=("SSM-MPC", "LK-MPC"), seeds=3)
    results = reproduce.run_reproduce(config, tmp_path, progress=False, report=False)
    assert {t.params["seed"] for t in captured["tasks"]} == {0}  # the tables stay the base seed's
    summary = results["seeds"]
    assert summary["seeds"] == [0, 1, 2]
    ssm = summary["designs"]["diamond_70A"]["controllers"]["SSM-MPC"]
    assert ssm["mean_error_mm"]["values"] == pytest.approx([0.10, 0.11, 0.12])
    assert ssm["laser_spot_mm"]["mean"] == pytest.approx(0.22)
    difference = summary["designs"]["diamond_70A"]["differences"]["SSM-MPC - LK-MPC"]
    assert difference["mean_error_mm"]["mean"] == pytest.approx(-0.1)
    assert difference["verdict"] == "SSM-MPC better than LK-MPC at 95 %"
    assert json.loads((tmp_path / "results.json").read_text())["seeds"]["seeds"] == [0, 1, 2]


def test_the_ablation_adds_the_paper_plain_ssm_and_the_shared_input_path_and_keeps_the_other_tasks() -> None:
    from ssmpc.models.ssm import SSMModel
    from ssmpc.report.sections import ablation_blocks
    from ssmpc.report.writer import render_markdown
    from ssmpc.results.assemble import _ablation

    plain = {t.name: t.key for t in plan_tasks(ReproduceConfig())}
    tasks = plan_tasks(ReproduceConfig(ablation=True))
    extra = [t for t in tasks if t.name not in plain]
    assert {t.name: t.key for t in tasks if t.name in plain} == plain
    variants = ["SSM-MPC-plain", "SSM-MPC-plain+path", "LK-MPC+path", "CC-MPC+path"]
    variants += ["SSM-MPC-plain+path+creep", "LK-MPC+path+creep", "CC-MPC+path+creep"]
    assert [t.controller for t in extra] == variants * 3
    config = extra[0].params["model_config"]
    assert config == {"reference_encoder": "embedding", "control_fit": "derivative"}
    SSMModel(**config)  # a valid configuration
    assert extra[1].params["model_config"] == config and extra[1].params["input_path"] == "shared"
    assert "input_path" not in extra[0].params  # the paper-plain SSM: its own path, the dead time only
    # the full path: the same options for every kind, and SSM-MPC's; the lag-only rows keep theirs
    full = {"input_features": "auto", "creep_time_constants": "cv"}
    assert [t.params.get("path_options") for t in extra[:7]] == [None] * 4 + [full] * 3
    default = {t.controller: t.params for t in tasks if t.design == "diamond_70A" and t.kind == "control"}
    assert default["SSM-MPC"]["input_path"] == "shared" and default["SSM-MPC"]["path_options"] == full
    assert default["SSM-MPC"]["model_config"] == {"reference_encoder": "embedding"}
    assert "input_path" not in default["LK-MPC"] and "path_options" not in default["CC-MPC"]
    assert extra[4].params["model_config"] == config and extra[4].params["input_path"] == "shared"
    assert extra[2].params["model_config"] == ReproduceConfig().model_config("koopman")
    with pytest.raises(ValueError, match="`ablation` must be true or false"):
        ReproduceConfig(ablation="yes")

    def record(mean: float) -> dict:
        return {
            "result": {
                "tracking": {"c": {"mean_error_mm": mean, "p95_error_mm": 2 * mean}},
                "laser_spot": {"mean_error_mm": 1.0},
                "model_config": {},
                "input_delay": {"input_delay": 1},
                "settings": {},
            }
        }

    shared = record(0.4)
    shared["result"]["input_delay"] = {"input_delay": 2, "input_lag": 0.05, "input_path": "shared"}
    full_path = record(0.3)
    full_path["result"]["input_delay"] = {
        "input_delay": 1,
        "input_lag": 0.1,
        "input_path": "shared",
        "input_features": "abs",
        "creep_time_constants": [0.5, 3.0],
    }
    cc_path = record(0.6)
    cc_path["result"]["input_delay"] = {
        "input_delay": 1,
        "input_lag": 0.0,
        "input_path": "shared",
        "input_features": "linear",
        "creep_time_constants": [],
        "unavailable": {"input_features": "'abs' for cc: ...", "creep_time_constants": "... for cc: ..."},
    }
    ssm = record(0.2)
    ssm["result"]["input_delay"] = full_path["result"]["input_delay"]
    rows = _ablation(
        {"SSM-MPC": ssm, "LK-MPC": record(0.25)},
        {
            "SSM-MPC-plain": record(0.5),
            "LK-MPC+path": shared,
            "LK-MPC+path+creep": full_path,
            "CC-MPC+path+creep": cc_path,
        },
    )
    assert rows["LK-MPC+path+creep"]["input_features"] == "abs"
    assert rows["LK-MPC+path+creep"]["creep_time_constants_s"] == [0.5, 3.0]
    assert rows["LK-MPC+path"]["input_features"] is None and rows["SSM-MPC"]["path_unavailable"] is None
    assert rows["SSM-MPC-plain"]["minus_ssm_mpc_mm"] == pytest.approx(0.3)
    assert rows["LK-MPC+path"]["input_path"] == "shared" and rows["LK-MPC+path"]["input_lag_s"] == 0.05
    assert rows["SSM-MPC"]["input_path"] == "shared" and rows["SSM-MPC"]["input_lag_s"] == 0.1
    assert rows["SSM-MPC-plain"]["input_path"] == "own" and rows["SSM-MPC-plain"]["input_lag_s"] is None
    assert rows["LK-MPC"]["p95_error_mm"] == pytest.approx(0.5) and rows["SSM-MPC"]["input_delay"] == 1
    text = render_markdown(ablation_blocks({"d": rows}))
    lines = text.splitlines()
    assert "## Ablation" in text
    assert "| d | SSM-MPC-plain | 0.500 | 1.000 | 1.000 | 1 | 0.300 | — | — |" in lines
    assert "| d | LK-MPC+path | 0.400 | 0.800 | 1.000 | 2 | 0.200 | 50 | — |" in text.splitlines()
    full_row = "| d | LK-MPC+path+creep | 0.300 | 0.600 | 1.000 | 1 | 0.100 | 100 | abs(u), creep 0.5/3 s |"
    assert full_row in text.splitlines()
    assert "| CC-MPC+path+creep |" in text and "| 0 | n/a: creep_time_constants, input_features |" in text
    assert "| d | SSM-MPC | 0.200 | 0.400 | 1.000 | 1 | 0.000 | 100 | abs(u), creep 0.5/3 s |" in lines
    assert "earlier version" not in text
    # a results file from before the SSM went through the shared path: its SSM-MPC had its own path
    former = {k: v for k, v in rows["SSM-MPC"].items() if k != "input_features"} | {"input_path": "own"}
    old_text = render_markdown(ablation_blocks({"d": {"SSM-MPC": former}}))
    assert "| d | SSM-MPC | 0.200 | 0.400 | 1.000 | 1 | 0.000 | own | own |" in old_text.splitlines()
    assert "from an earlier version, whose SSM-MPC had its own input lag" in old_text


def test_cache_keys_follow_the_code(monkeypatch) -> None:
    import ssmpc.results.reproduce as reproduce

    fingerprint = reproduce.code_fingerprint()
    assert len(fingerprint) == 16 and fingerprint == reproduce.code_fingerprint()
    before = task_key({"a": 1})
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda: "0" * 16)  # as if a source file changed
    assert task_key({"a": 1}) != before


def test_cache_skips_finished_tasks_and_recomputes_changed_or_broken_ones(tmp_path, monkeypatch) -> None:
    calls: list[str] = []

    def fake(params, out_dir):
        calls.append(params["design"] + ("/" + params["controller"] if "controller" in params else ""))
        return {"value": len(calls), "design": params["design"], "files": {}}

    monkeypatch.setitem(reproduce._RUNNERS, "collect", fake)
    monkeypatch.setitem(reproduce._RUNNERS, "control", fake)
    config = ReproduceConfig.quick(controllers=("SSM-MPC", "CC-MPC"))
    tasks = plan_tasks(config)
    records, stats = run_tasks(tasks, tmp_path, jobs=1, progress=False)
    assert calls == ["diamond_70A", "diamond_70A/SSM-MPC", "diamond_70A/CC-MPC"]
    assert stats["skipped"] == [] and len(stats["ran"]) == 3
    for task in tasks:
        cached = json.loads(task.cache_path(tmp_path).read_text())
        assert cached["key"] == task.key and cached["result"] == records[task.name]["result"]
    # a rerun runs nothing and returns the same records
    again, stats = run_tasks(tasks, tmp_path, jobs=1, progress=False)
    assert len(calls) == 3 and stats["ran"] == [] and len(stats["skipped"]) == 3
    assert {k: v["result"] for k, v in again.items()} == {k: v["result"] for k, v in records.items()}
    # a broken cache file (interrupted write from elsewhere) is recomputed
    tasks[2].cache_path(tmp_path).write_text("{not json")
    _, stats = run_tasks(tasks, tmp_path, jobs=1, progress=False)
    assert stats["ran"] == [tasks[2].name] and calls[-1] == "diamond_70A/CC-MPC"
    # a changed configuration recomputes the tasks it touches only
    changed = plan_tasks(ReproduceConfig.quick(controllers=("SSM-MPC", "CC-MPC"), spot_duration_s=6.0))
    _, stats = run_tasks(changed, tmp_path, jobs=1, progress=False)
    assert sorted(stats["ran"]) == sorted(t.name for t in changed if t.kind == "control")
    assert len(calls) == 6


# --------------------------------------------------------------------------- the laser-spot plant
def test_laser_spot_plant_moves_the_tissue_and_scores_the_spot() -> None:
    from ssmpc.results.spot import LaserSpotPlant, spot_metrics
    from ssmpc.testbed import TestbedPlant

    plant = LaserSpotPlant(TestbedPlant("diamond_70A", seed=0), motion_seed=4)
    error0, where = plant.spot_error()
    assert error0 == pytest.approx(0.0, abs=1e-6)  # the tumour point is where the beam hits at rest
    np.testing.assert_allclose(where, plant.driver.tumour_point_mm, atol=1e-6)
    reference = plant.tip_reference(3.0)
    assert reference.measurement_names == ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")
    assert reference.n_samples == 121 and reference.metadata["name"] == "laser_spot"
    np.testing.assert_allclose(
        np.linalg.norm(reference.tip - reference.channels(["tip2_x", "tip2_y", "tip2_z"]), axis=1),
        1.0,
        atol=1e-9,
    )
    assert np.ptp(reference.tip[:, 2]) > 1.0  # respiration moves the target by millimetres
    # with the cables at rest the spot drifts off the tumour as the tissue moves
    plant.reset(seed=0)
    rest = plant.input_lower
    for _ in range(80):
        plant.step(rest)
    errors = np.array(plant.spot_errors_mm)
    assert errors.shape == (80,) and np.all(np.isfinite(errors))
    assert plant.spot_times[-1] == pytest.approx(2.0) and errors.max() > 0.5
    metrics = spot_metrics(errors, np.array(plant.spot_times))
    assert metrics["hit_fraction"] == pytest.approx(1.0)
    assert metrics["mean_error_mm"] == pytest.approx(np.mean(errors[np.array(plant.spot_times) >= 1.0]))
    plant.reset(seed=0)
    assert plant.spot_errors_mm == [] and plant.spot_error()[0] == pytest.approx(0.0, abs=1e-6)


def test_spot_metrics_on_misses() -> None:
    from ssmpc.results.spot import spot_metrics

    times = np.arange(10) * 0.5
    metrics = spot_metrics(np.array([1.0] * 4 + [np.nan] * 2 + [3.0] * 4), times)
    assert metrics["hit_fraction"] == pytest.approx(6 / 8) and metrics["mean_error_mm"] == pytest.approx(
        2.0 + 1 / 3
    )
    assert np.isnan(spot_metrics(np.full(10, np.nan), times)["mean_error_mm"])


# --------------------------------------------------------------------------- CLI errors
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--jobs", "0"], "--jobs must be an integer >= 1; received 0"),
        (["--seed", "-2"], "--seed must be an integer >= 0; received -2"),
        (["--seeds", "0"], "--seeds must be an integer >= 1; received 0"),
        (["--designs", "octagon_50A"], "unknown design 'octagon_50A'"),
        (["--references", "circle_3s"], "`references` must be some of"),
        (["--model-set", "ssm"], "`--model-set` expects KIND.KEY=VALUE"),
        (["--model-set", "ssm.nope=1"], "`--model-set ssm.nope=1`: unknown hyper-parameter of 'ssm'"),
        (["--model-set", "ssm.linear_refit=bad"], "`linear_refit` must be one of"),
    ],
)
def test_bad_arguments_give_one_clear_line(tmp_path, capsys, argv, message) -> None:
    code = main(["reproduce", "--out", str(tmp_path / "out"), "--quick", "--no-progress", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("ssmpc: error: ") and message in err
    assert not (tmp_path / "out" / "cache").exists()  # nothing ran


def test_out_must_not_be_a_file(tmp_path, capsys) -> None:
    target = tmp_path / "file.txt"
    target.write_text("x")
    assert main(["reproduce", "--out", str(target), "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out must be a directory" in err
