"""The shared input path's |u| features and creep filters (:mod:`ssmpc.models.path_inputs`): the
wrapper's dynamics and files, the exact held filters, the selection and its parsimony rule, the
kinds that cannot take them, and the options' errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ssmpc.control.testing import TRACKER_CHANNELS, assert_dynamics_derivatives
from ssmpc.datasets import Trajectory
from ssmpc.models import MODEL_KINDS, load_model, save_model
from ssmpc.models.delay import fit_model, parsimonious_choice, select_input_path
from ssmpc.models.input_path import InputPathModel
from ssmpc.models.path_inputs import PathFilters, choose_input_features, virtual_input_names

DATA = Path(__file__).parent / "data"
#: small, search-free SSM
SSM = {"n_state": 4, "order": 2, "alpha": 1e-3, "control_fit": "derivative"}


@pytest.fixture(autouse=True)
def _test_kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODEL_KINDS, "linear-test", "ssmpc.control.testing:LinearTestModel")


@pytest.fixture(scope="module")
def data(real_data: tuple[list[Trajectory], list[Trajectory]]) -> tuple[list[Trajectory], list[Trajectory]]:
    decays, forced = real_data
    return decays[:3], [run.slice(0, 400) for run in forced[:2]]


# --------------------------------------------------------------------------- a known system
def _truth_runs(
    n_runs: int, creep: float, absolute: float, samples: int = 600, seed: int = 0
) -> list[Trajectory]:
    """Forced runs of a discrete linear system (2 states seen by the 6 tracker channels, 2 signed
    inputs held 2-12 samples about rest 0) driven by ``u``, by ``creep`` x a 1.5 s creep state of
    ``u`` and by ``absolute`` x ``|u|``."""
    rng = np.random.default_rng(seed)
    dt, e = 0.025, np.exp(-0.025 / 1.5)
    A = np.array([[0.93, 0.05], [-0.05, 0.93]])
    B = np.array([[0.08, 0.02], [-0.03, 0.07]])
    C = np.zeros((6, 2))
    C[1, 0] = C[2, 1] = 1.0
    C[4, 0], C[5, 1] = 1.02, 1.04
    runs = []
    for _ in range(n_runs):
        holds = rng.integers(2, 13, size=samples)
        u = np.repeat(rng.uniform(-1.0, 1.0, size=(samples, 2)), holds, axis=0)[:samples]
        x, c = np.zeros(2), u[0].copy()
        z = np.empty((samples, 6))
        for k in range(samples):
            z[k] = C @ x
            x = A @ x + B @ (u[k] + creep * c + absolute * np.abs(u[k]))
            c = u[k] + (c - u[k]) * e
        z += 1e-3 * rng.standard_normal(z.shape)
        runs.append(Trajectory(np.arange(samples) * dt, z, u, TRACKER_CHANNELS, ("cable_y", "cable_z")))
    return runs


def _held_out_error(model: Any, runs: list[Trajectory]) -> float:
    errors = [
        np.nanmean(np.linalg.norm(model.predict(r, horizon=1.0).measurements - r.measurements, axis=1))
        for r in runs
    ]
    return float(np.mean(errors))


def test_a_known_creep_and_abs_effect_is_chosen_and_lowers_the_held_out_error() -> None:
    forced, held = _truth_runs(4, creep=0.8, absolute=0.5), _truth_runs(2, 0.8, 0.5, seed=9)
    model, report = select_input_path(
        "koopman", {"basis": "none"}, [], forced, lags=(0.0,), candidates=(0,), max_delay=0,
        input_features="auto", creep_grid=((), (0.5, 3.0)),
    )  # fmt: skip
    assert report["input_features"] == "abs"  # the inputs swing both ways about rest
    assert report["creep_time_constants"] == [0.5, 3.0], report["creep_scores_mm"]
    assert report["creep_scores_mm"]["(0.5, 3)"] < 0.7 * report["creep_scores_mm"]["()"]
    assert "unavailable" not in report
    assert model.n_creep_ == 2 * 2 * 2 and model.input_features_ == "abs"
    plain = InputPathModel("koopman", {"basis": "none"}).fit([], forced)
    abs_only = InputPathModel("koopman", {"basis": "none"}, 0.0, "abs").fit([], forced)
    error, error_abs, error_plain = (_held_out_error(m, held) for m in (model, abs_only, plain))
    assert error < 0.5 * error_abs < 0.5 * error_plain, (error, error_abs, error_plain)


def test_without_a_creep_effect_the_parsimony_rule_keeps_no_creep() -> None:
    forced = _truth_runs(4, creep=0.0, absolute=0.0, seed=3)
    _, report = select_input_path(
        "koopman", {"basis": "none"}, [], forced, lags=(0.0,), candidates=(0,), max_delay=0,
        creep_grid=((), (0.5, 3.0)),
    )  # fmt: skip
    scores = report["creep_scores_mm"]
    assert report["creep_time_constants"] == [] and report["input_features"] == "linear"
    assert scores["(0.5, 3)"] > 0.95 * scores["()"], scores  # not better by more than 5 %


def test_the_parsimony_rule_takes_the_smallest_set_within_five_percent() -> None:
    sets = [(), (0.5, 3.0), (0.5, 3.0, 10.0)]
    assert parsimonious_choice(sets, [1.00, 0.93, 0.90]) == 1  # 0.93 <= 1.05 * 0.90 < 1.00
    assert parsimonious_choice(sets, [0.94, 0.93, 0.90]) == 0
    assert parsimonious_choice(sets, [1.00, 0.96, 0.90]) == 2
    assert parsimonious_choice([(0.5,), (3.0,)], [0.91, 0.90]) == 1  # same size: the lower score
    assert parsimonious_choice(sets, [np.inf, np.nan, 1.0]) == 2
    assert parsimonious_choice(sets, [np.inf, np.nan, np.inf]) == 0
    assert parsimonious_choice(sets, [1.0, 0.45, 0.3], margin=0.6) == 1  # a wider margin
    with pytest.raises(ValueError, match="`sets` and `scores` must be as long and not empty"):
        parsimonious_choice(sets, [1.0])


# ------------------------------------------------------------------ the wrapper's dynamics
@pytest.mark.parametrize("inner", ["koopman", "ssm"])
def test_jacobians_with_creep_and_abs_match_finite_differences_and_casadi(inner: str, data: tuple) -> None:
    decays, forced = data
    config = {"basis": "none"} if inner == "koopman" else SSM
    model = InputPathModel(inner, config, 0.05, "abs", (0.5, 3.0)).fit(decays, forced)
    assert model.n_state_ == model.n_inner_ + 2 + 8 and model.n_memory_ == 10
    run, k = forced[0], 80
    x = model.encode(run.measurements[k - model.n_history_ + 1 : k + 1], inputs=run.inputs[: k + 1])
    u = run.inputs[k] + 0.01  # off the data's grid, where |.| is smooth but curved
    _, B = assert_dynamics_derivatives(model, x, u, symbolic_rtol=1e-8)
    assert np.any(np.abs(B[model.n_inner_ + 2 :, :]) > 0)  # the creep states move with u


def test_the_held_creep_filters_are_exact_and_the_discrete_model_is_driven_as_fitted(data: tuple) -> None:
    rng = np.random.default_rng(4)
    u, dt = rng.uniform(-1.0, 1.0, size=(40, 2)), 0.025
    path = PathFilters(0.05, "abs", (0.1, 0.5), np.zeros(2), np.array([1.0, 2.0]))
    run = path.run(u, dt)
    # reference: fine explicit integration of a' = (u - a) / tau, c' = (g(u_s) - c) / tau_i per step
    fine, a, c = 4000, u[0].copy(), np.tile(path.g(path.scaled(u[0])), 2)
    averages = []
    for k in range(len(u)):
        target, total_a, total_c = np.tile(path.g(path.scaled(u[k])), 2), np.zeros(2), np.zeros(8)
        np.testing.assert_allclose(run.lag[k], a, atol=2e-4)
        np.testing.assert_allclose(run.creep[k], c, atol=2e-4)
        for _ in range(fine):
            a = a + dt / fine * (u[k] - a) / 0.05
            c = c + dt / fine * (target - c) / path.creep_taus
            total_a, total_c = total_a + a / fine, total_c + c / fine
        averages.append(np.concatenate([path.g(path.scaled(total_a)), total_c]))
    np.testing.assert_allclose(run.virtual, np.array(averages), atol=2e-4)
    np.testing.assert_allclose(run.creep_end, c, atol=2e-4)
    # the discrete wrapper steps exactly the states and the inner inputs its fit saw
    decays, forced = data
    model = InputPathModel("koopman", {"basis": "none"}, 0.05, "abs", (0.5, 3.0)).fit(decays, forced)
    inputs = forced[1].inputs[:60]
    fitted = model.path_.run(inputs, model.dt_)
    x = model.encode(forced[1].measurements[:1], inputs=inputs[:1])
    xi = x[: model.n_inner_].copy()
    for k in range(59):
        x = model.transition(x, inputs[k])
        xi = model.inner_.transition(xi, fitted.virtual[k])
        np.testing.assert_allclose(
            x[model.n_inner_ :], np.concatenate([fitted.lag[k + 1], fitted.creep[k + 1]])
        )
        np.testing.assert_allclose(x[: model.n_inner_], xi, rtol=1e-12, atol=1e-12)


def test_virtual_inputs_are_named_after_the_inputs_and_auto_follows_the_rule() -> None:
    names = virtual_input_names(("tension_y_pos", "tension_y_neg"), "abs", (0.5, 3.0))
    assert names[:4] == ("tension_y_pos", "tension_y_neg", "|tension_y_pos|", "|tension_y_neg|")
    assert names[4] == "creep0.5s(tension_y_pos)" and names[-1] == "creep3s(|tension_y_neg|)"
    assert len(names) == 4 + 2 * 4
    assert virtual_input_names(("u",), "linear", (0.5,)) == ("u", "creep0.5s(u)")
    both = _truth_runs(1, 0.0, 0.0, samples=50)
    one_way = [both[0].replace(inputs=np.abs(both[0].inputs))]
    rest, scale = np.zeros(2), np.ones(2)
    assert choose_input_features("auto", both, rest, scale) == "abs"
    assert choose_input_features("auto", one_way, rest, scale) == "linear"
    assert choose_input_features("linear", both, rest, scale) == "linear"


def test_memory_encode_and_reference_states_carry_the_creep_states(data: tuple) -> None:
    decays, forced = data
    model = InputPathModel("koopman", {"basis": "none"}, 0.0, "linear", (0.5,)).fit(decays, forced)
    assert (model.n_lag_, model.n_creep_, model.n_memory_) == (0, 2, 2)
    run = forced[0]
    window, history = run.measurements[70:71], run.inputs[:71]
    memory = model.memory_states(history[:30])
    for k in range(30, 71):
        memory = model.memory_states(history[k : k + 1], initial=memory)
    np.testing.assert_allclose(memory, model.memory_states(history), rtol=1e-12, atol=1e-12)
    # the carried memory stands in for a history too short to hold the creep states
    x = model.encode_with_memory(window, history[-5:], memory)
    np.testing.assert_allclose(x, model.encode(window, inputs=history), atol=1e-12)
    assert not np.allclose(model.encode(window, inputs=history[-5:]), x)
    np.testing.assert_array_equal(model.tracking_mask()[-2:], [0.0, 0.0])
    reference = model.encode_sequence(run.measurements[:3])
    np.testing.assert_array_equal(reference[:, -2:], 0.0)  # the creep states at rest
    with pytest.raises(ValueError, match=r"`initial` must have shape \(2,\) \(the memory states\)"):
        model.memory_states(history, initial=np.zeros(3))
    for wrong in (np.zeros(1), np.zeros(3)):
        with pytest.raises(ValueError, match=r"`memory` must have shape \(2,\) \(the memory states\)"):
            model.encode_with_memory(window, history[-5:], wrong)


# ------------------------------------------------------------------------------- files
def test_a_full_path_file_round_trips(data: tuple, tmp_path: Path) -> None:
    from ssmpc.models.io import read_manifest

    decays, forced = data
    model = InputPathModel("koopman", {"basis": "none"}, 0.05, "auto", (0.5, 3.0)).fit(
        decays, forced, input_delay=1
    )
    path = save_model(tmp_path / "full.npz", model)
    manifest = read_manifest(path)
    assert manifest["config"]["input_features"] == "auto" and manifest["values"]["input_features"] == "abs"
    assert manifest["summary"]["creep_time_constants"] == [0.5, 3.0] and manifest["summary"]["n_creep"] == 8
    loaded = load_model(path)
    assert loaded.input_names_ == model.input_names_ == ("y_motor_cmd", "z_motor_cmd")
    assert loaded.virtual_input_names_ == model.virtual_input_names_
    assert loaded.fitted_config()["input_features"] == "abs"
    np.testing.assert_array_equal(loaded.input_rest_, model.input_rest_)
    run = forced[1].slice(0, 150)
    np.testing.assert_array_equal(
        loaded.predict(run, horizon=1.0).measurements, model.predict(run, horizon=1.0).measurements
    )
    assert json.dumps(loaded.summary(), sort_keys=True) == json.dumps(model.summary(), sort_keys=True)


def test_a_file_from_before_the_creep_options_loads_as_the_lag_only_path(data: tuple) -> None:
    """tests/data/input_path_v1_koopman.npz was written by the lag-only path (no `input_features`
    in its configuration or values): it loads with the defaults and predicts what the lag-only path
    fitted today does."""
    from ssmpc.models.io import read_manifest

    path = DATA / "input_path_v1_koopman.npz"
    manifest = read_manifest(path)
    assert "input_features" not in manifest["config"] and "input_features" not in manifest["values"]
    old = load_model(path)
    assert (old.input_features, old.creep_time_constants, old.input_features_) == ("linear", (), "linear")
    assert old.n_creep_ == 0 and old.path_.is_lag_only and old.n_state_ == old.n_inner_ + 2
    decays, forced = data
    today = InputPathModel("koopman", {"basis": "none"}, 0.05).fit(decays, forced, input_delay=1)
    run = forced[1].slice(0, 150)
    # to 1e-9 mm, not bit for bit: a fit on another CPU or BLAS differs in the last bits (1e-14 mm
    # between the machine that wrote the file and this one); a misread file is off by far more
    np.testing.assert_allclose(
        old.predict(run, horizon=1.0).measurements,
        today.predict(run, horizon=1.0).measurements,
        rtol=0,
        atol=1e-9,
    )


# ------------------------------------------------------------ kinds that cannot take them
def test_cc_cannot_take_virtual_inputs_and_the_selection_says_so(data: tuple) -> None:
    decays, forced = data
    with pytest.raises(
        ValueError,
        match=r"`creep_time_constants` must be \(\) for inner kind 'cc' \(its input map comes from",
    ):
        InputPathModel("cc", {"refine": False}, 0.0, "linear", (0.5,)).fit(decays, forced)
    with pytest.raises(
        ValueError, match=r"`input_features` must be 'linear' for inner kind 'cc' .*; received 'abs'"
    ):
        InputPathModel("cc", {"refine": False}, 0.0, "abs").fit(decays, forced)
    with pytest.raises(ValueError, match=r"received 'auto' \(the rule chose 'abs' on these runs\)"):
        InputPathModel("cc", {"refine": False}, 0.0, "auto").fit(decays, forced)
    with pytest.raises(ValueError, match=r"for inner kind 'linear-test' \(its four cable inputs are fixed"):
        InputPathModel("linear-test", {}, 0.0, "abs").fit()
    model, report = select_input_path(
        "cc", {"refine": False}, decays, forced, lags=(0.0,), candidates=(0,), max_delay=0,
        input_features="auto", creep_grid=((), (0.5, 3.0)),
    )  # fmt: skip
    assert report["input_features"] == "linear" and report["creep_time_constants"] == []
    assert report["creep_scores_mm"]["(0.5, 3)"] == np.inf
    assert report["creep_scores_mm"]["()"] == report["scores_mm"]["d=0,tau=0"]
    assert set(report["unavailable"]) == {"input_features", "creep_time_constants"}
    assert "one gain per bending plane" in report["unavailable"]["creep_time_constants"]
    assert model.inner_.kind == "cc" and model.n_creep_ == 0
    # asked for explicitly (not by a rule or the score), an option the kind cannot take is an error
    explicit = {"lags": (0.0,), "candidates": (0,), "max_delay": 0}
    with pytest.raises(ValueError, match=r"`input_features` must be 'linear' or 'auto' for inner kind 'cc'"):
        select_input_path("cc", {"refine": False}, decays, forced, input_features="abs", **explicit)
    with pytest.raises(ValueError, match=r"`creep_time_constants` must be \(\) or chosen by cross-valid"):
        select_input_path("cc", {"refine": False}, decays, forced, creep_grid=((0.5,),), **explicit)


# ------------------------------------------------------------------------------ options
def test_fit_model_takes_the_path_options(data: tuple) -> None:
    decays, forced = data
    options = {"input_features": "abs", "creep_time_constants": (0.5,)}
    model, report = fit_model("ssm", decays, forced, SSM, 1, "shared", options)
    assert model.kind == "input_path" and model.input_delay_ == 1
    assert report["input_features"] == "abs" and report["creep_time_constants"] == [0.5]
    assert report["creep_scores_mm"] == {}  # a single set is taken as it is
    assert model.inner_.n_state_ == 4 and model.inner_.n_input_ == 2 * 2 + 4  # [u_s, |u_s|], their creep
    # the SSM's former own creep option is gone: the path is the only place for it
    with pytest.raises(TypeError, match="creep_time_constants"):
        fit_model("ssm", decays, forced, SSM | {"creep_time_constants": "cv"}, 1, "shared", options)
    # the defaults are the lag-only path: the report says so and nothing is scored
    _, report = fit_model("koopman", decays, forced, {"basis": "none"}, 1, "shared")
    assert (report["input_features"], report["creep_time_constants"], report["creep_scores_mm"]) == (
        "linear",
        [],
        {},
    )


def test_bad_options_name_the_field(data: tuple) -> None:
    decays, forced = data
    with pytest.raises(
        ValueError, match=r"`input_features` must be one of \['linear', 'abs', 'auto'\]; received 'sq'"
    ):
        InputPathModel("koopman", {}, 0.0, "sq").fit(decays, forced)
    with pytest.raises(
        ValueError, match=r"`creep_time_constants` must be a sequence of distinct finite time"
    ):
        InputPathModel("koopman", {}, 0.0, "linear", (-1.0,)).fit(decays, forced)
    with pytest.raises(ValueError, match=r"`creep_time_constants` .*; received \(0.5, 0.5\)"):
        InputPathModel("koopman", {}, 0.0, "linear", (0.5, 0.5)).fit(decays, forced)
    with pytest.raises(
        ValueError, match=r"`path_options` keys must be among .*; received unknown \['creep'\]"
    ):
        fit_model("koopman", decays, forced, {}, 1, "shared", {"creep": "cv"})
    with pytest.raises(
        ValueError, match=r"`path_options` with \|u\| features or creep filters need input_path="
    ):
        fit_model("koopman", decays, forced, {}, 1, "own", {"creep_time_constants": "cv"})
    with pytest.raises(
        ValueError, match=r"`creep_time_constants` must be 'cv' or a sequence .*; received 'auto'"
    ):
        fit_model("koopman", decays, forced, {}, 1, "shared", {"creep_time_constants": "auto"})
    with pytest.raises(ValueError, match=r"`creep_grid` needs `creep_time_constants`='cv'; received"):
        fit_model("koopman", decays, forced, {}, 1, "shared", {"creep_grid": [[1.0]]})
    with pytest.raises(ValueError, match=r"`creep_grid` must hold at least one set of time constants"):
        select_input_path("koopman", {}, decays, forced, creep_grid=())
    with pytest.raises(ValueError, match=r"`input_features` must be one of .*; received 'square'"):
        select_input_path("koopman", {}, decays, forced, input_features="square")


def test_the_cli_offers_the_path_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ssmpc.cli.main import main
    from ssmpc.datasets import real_data_path

    real = real_data_path()
    argv = ["fit", "koopman", "--decays", str(real / "decays.npz"), "--forced", str(real / "forced.npz")]
    argv += [
        "--out",
        str(tmp_path / "m.npz"),
        "--set",
        "basis=none",
        "--set",
        "dimension=null",
        "--input-delay",
        "1",
    ]
    assert main([*argv, "--path-creep", "cv"]) == 2
    assert "`--path-creep` sets an option of the shared input path and needs `--input-path shared`" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main([*argv, "--input-path", "shared", "--path-creep", "0.5,-3"])
    assert (
        "argument --path-creep: expected 'none', 'cv' or distinct time constants" in capsys.readouterr().err
    )
    code = main([*argv, "--input-path", "shared", "--path-features", "auto", "--path-creep", "0.5", "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert (
        result["config"]["creep_time_constants"] == [0.5] and result["input_delay"]["input_features"] == "abs"
    )
    assert result["summary"]["n_creep"] == 4 and load_model(tmp_path / "m.npz").n_creep_ == 4


def test_the_loop_carries_the_paths_creep_states_beyond_its_input_memory(data: tuple) -> None:
    """The full path around Koopman on its own plant: after 20 s the loop's state holds the plant's
    lag and creep states (carried as memory, one command at a time), which the remembered 1 s of
    inputs cannot give; it tracks a reachable circle."""
    from ssmpc.closed_loop import ModelPlant, TrackingSettings, track

    decays, forced = data
    model = InputPathModel("koopman", {"basis": "none"}, 0.05, "abs", (0.5, 3.0)).fit(decays, forced)
    n = model.n_lag_ + model.n_creep_
    x0 = model.encode(decays[0].measurements[-1:])  # at rest: the lag at the rest input, creep 0
    states: list[np.ndarray] = []

    class RecordingPlant(ModelPlant):
        def step(self, command: np.ndarray) -> np.ndarray:
            out = super().step(command)
            states.append(self.x.copy())
            return out

    dt, period = model.dt_, 4.0
    t = np.arange(int(round(3 * period / dt))) * dt  # three periods: the last one is periodic
    phase = 2 * np.pi * t / period
    u = model.input_rest_ + 500.0 * np.column_stack([np.sin(phase), np.cos(phase)])
    last = slice(2 * t.size // 3, None)
    reference = Trajectory(
        t[last] - t[last][0],
        model.decode(model.simulate(x0, u, dt))[last],
        u[last],
        model.measurement_names_,
        model.input_names_,
        metadata={"name": "circle_4s", "period_s": period},
    )
    plant = RecordingPlant(model, dt, np.full(2, -1100.0), np.full(2, 1100.0), x0=x0)
    result = track(
        plant, model, reference, TrackingSettings(r_weight=1e-3, horizon=10, cost="tip"), duration=20.0
    )
    estimate = result.log.channels([f"x{i}" for i in range(model.n_state_)])[1:, -n:]
    truth = np.array(states[:-1])[:, -n:]  # the plant's state at each measurement after the first
    scale = np.max(np.abs(truth[:, model.n_lag_ :]))
    assert scale > 0.05  # the creep states moved
    np.testing.assert_allclose(estimate[-200:], truth[-200:], atol=1e-6 * max(scale, 1.0))
    remembered = model.memory_states(np.asarray(result.log.inputs)[-40:])[-model.n_creep_ :]
    assert np.max(np.abs(remembered - truth[-1, model.n_lag_ :])) > 0.01 * scale
    # measured 0.007 mm on a circle of 13 mm (the state cost, which weighs the nearly still axial
    # coordinate by its tiny variance, chases it with |u| at the bounds: 1.1 mm)
    assert result.metrics["mean_error_mm"] < 0.05 and result.metrics["bound_violations"] == 0
