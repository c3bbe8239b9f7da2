"""The shared input path (:mod:`ssmpc.models.input_path`) and the joint dead-time / lag search."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ssmpc.control.testing import CABLE_NAMES, TRACKER_CHANNELS, assert_dynamics_derivatives
from ssmpc.datasets import Trajectory
from ssmpc.models import MODEL_KINDS, discretize, load_model, save_model
from ssmpc.models.delay import fit_model, select_input_path
from ssmpc.models.input_path import InputPathModel
from ssmpc.models.path_inputs import PathFilters

TEST_KINDS = {
    "linear-test": "ssmpc.control.testing:LinearTestModel",
    "polynomial-test": "ssmpc.control.testing:PolynomialTestModel",
}


@pytest.fixture(autouse=True)
def _test_kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    for kind, target in TEST_KINDS.items():
        monkeypatch.setitem(MODEL_KINDS, kind, target)


def _runs(
    truth: Any, n_runs: int, samples: int = 400, seed: int = 0, noise: float = 1e-3
) -> list[Trajectory]:
    """Forced runs of ``truth`` (an InputPathModel) under inputs held for 2-8 samples."""
    rng = np.random.default_rng(seed)
    dt = truth.dt_
    step = discretize(truth, dt)
    runs = []
    for _ in range(n_runs):
        holds = rng.integers(2, 9, size=samples)
        levels = rng.uniform(0.2, 0.8, size=(samples, 4))
        u = np.repeat(levels, holds, axis=0)[:samples]
        x = np.concatenate([np.zeros(truth.n_inner_), u[0, : truth.n_lag_]])  # the lag at rest on u[0]
        z = np.empty((samples, 6))
        for k in range(samples):
            z[k] = truth.decode(x)
            x = step.step(x, u[k])
        z += noise * rng.standard_normal(z.shape)
        runs.append(
            Trajectory(
                np.arange(samples) * dt, z, u, TRACKER_CHANNELS, CABLE_NAMES, metadata={"kind": "forced"}
            )
        )
    return runs


def _state(model: InputPathModel, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.concatenate([0.1 * rng.standard_normal(model.n_inner_), rng.uniform(0.3, 0.7, model.n_lag_)])
    return x, rng.uniform(0.2, 0.8, model.n_input_)


@pytest.mark.parametrize("inner", ["linear-test", "polynomial-test"])
def test_no_lag_is_the_inner_model_and_a_vanishing_lag_tends_to_it(inner: str) -> None:
    wrapped = InputPathModel(inner, {}, 0.0).fit()
    bare = wrapped.inner_
    x, u = _state(wrapped)
    assert wrapped.n_state_ == bare.n_state_ and wrapped.n_memory_ == 0
    assert (wrapped.label, bare.label) == (f"{inner}+path", inner)  # what the CLI prints
    np.testing.assert_array_equal(discretize(wrapped, 0.025).step(x, u), discretize(bare, 0.025).step(x, u))
    lagged = InputPathModel(inner, {}, 0.05).fit()
    xa = np.concatenate([x, u])  # the lag state at the input: the inner model sees u
    if bare.time_domain == "continuous":
        np.testing.assert_allclose(lagged.rhs(xa, u), np.concatenate([bare.rhs(x, u), np.zeros(4)]))
    else:
        for tau, tol in ((1e-6, 1e-4), (1e-9, 1e-7)):  # the step average weighs a - u by ~tau / dt
            tiny = InputPathModel(inner, {}, tau).fit()
            z = np.concatenate([x, np.full(4, 0.1)])  # any lag state is forgotten within one step
            np.testing.assert_allclose(
                tiny.transition(z, u)[: bare.n_state_], bare.transition(x, u), atol=tol
            )
            np.testing.assert_allclose(tiny.transition(z, u)[bare.n_state_ :], u, atol=tol)


@pytest.mark.parametrize("inner", ["linear-test", "polynomial-test"])
def test_jacobians_match_finite_differences_and_casadi(inner: str) -> None:
    model = InputPathModel(inner, {}, 0.05).fit()
    x, u = _state(model)
    assert_dynamics_derivatives(model, x, u)


def test_the_lag_filter_is_exact_for_held_inputs() -> None:
    rng = np.random.default_rng(3)
    u, dt, tau = rng.uniform(size=(30, 2)), 0.025, 0.05
    run = PathFilters.lag_only(tau, 2).run(u, dt)
    v, a = run.virtual, run.lag_end
    # reference: fine integration of a' = (u - a) / tau within each held step
    state, fine, averages = u[0].copy(), 2000, []
    for k in range(len(u)):
        total = np.zeros(2)
        for _ in range(fine):
            state = state + (dt / fine) * (u[k] - state) / tau
            total += state / fine
        averages.append(total)
    np.testing.assert_allclose(v, np.array(averages), atol=1e-3)
    np.testing.assert_allclose(a, state, atol=1e-3)


def test_the_lag_alone_is_a_path_with_rest_0_and_scale_1_and_steps_as_computed_by_hand() -> None:
    model = InputPathModel("linear-test", {"n_state": 2}, 0.05).fit()  # z+ = A z + B (v - 0.5)
    inner, path = model.inner_, model.path_
    assert path.is_lag_only and (path.features, path.taus) == ("linear", ())
    np.testing.assert_array_equal(path.rest, np.zeros(4))
    np.testing.assert_array_equal(path.scale, np.ones(4))
    # the inner model keeps the inputs' names and rest (not the path's rest 0)
    assert model.virtual_input_names_ == model.input_names_ == inner.input_names_
    np.testing.assert_array_equal(model.input_rest_, np.full(4, 0.5))
    values, arrays = model.fitted_arrays()  # files as before the path was unified: no path.* arrays
    assert "input_names" not in values and not any(k.startswith("path.") for k in arrays)
    x, u = _state(model)
    xi, a = x[:2], x[2:]
    e = np.exp(-model.dt_ / 0.05)
    v = u + (a - u) * 0.05 / model.dt_ * (1.0 - e)  # the lag's step average
    expected = np.concatenate([inner.A_ @ xi + inner.B_ @ (v - 0.5), u + (a - u) * e])
    np.testing.assert_allclose(model.transition(x, u), expected, rtol=1e-13, atol=1e-15)


def test_an_mpc_given_no_rest_state_starts_with_the_lag_states_at_the_rest_input() -> None:
    from ssmpc.control import MPCProblem

    model = InputPathModel("linear-test", {"n_state": 2}, 0.05).fit()
    np.testing.assert_array_equal(model.rest_state(), [0.0, 0.0, 0.5, 0.5, 0.5, 0.5])
    problem = MPCProblem(model, dt=model.dt_, horizon=3, u_min=0.0, u_max=1.0)
    np.testing.assert_array_equal(problem.x_rest, model.rest_state())
    no_lag = InputPathModel("linear-test", {"n_state": 2}, 0.0).fit()
    np.testing.assert_array_equal(MPCProblem(no_lag, dt=no_lag.dt_, u_min=0.0, u_max=1.0).x_rest, [0.0, 0.0])


def test_the_joint_search_finds_a_known_lag_and_the_model_file_round_trips(tmp_path: Any) -> None:
    # a linear system (two states, well observed by the six channels) behind a 50 ms lag
    truth = InputPathModel("linear-test", {"n_state": 2}, 0.05).fit()
    forced = _runs(truth, 4)
    model, report = select_input_path("koopman", {"basis": "none"}, [], forced, candidates=(0, 1))
    assert report["input_path"] == "shared"
    assert (report["input_delay"], report["input_lag"]) == (0, 0.05), report["scores_mm"]
    assert model.kind == "input_path" and model.input_lag == 0.05 and model.n_lag_ == 4
    assert set(report["scores_mm"]) >= {"d=0,tau=0", "d=1,tau=0.05", "d=0,tau=0.15"}
    held = _runs(truth, 1, seed=7)[0]
    predicted = model.predict(held, horizon=1.0)
    error = np.nanmean(np.linalg.norm(predicted.measurements - held.measurements, axis=1))
    assert error < 0.01, error  # the outputs' spread is 0.2 mm, their noise 0.001 mm
    path = save_model(tmp_path / "path.npz", model)
    loaded = load_model(path)
    assert type(loaded) is InputPathModel and loaded.inner_.kind == "koopman"
    from ssmpc.models.io import read_manifest

    manifest = read_manifest(path)
    assert manifest["kind"] == "input_path" and manifest["config"]["inner"] == "koopman"
    assert manifest["summary"]["inner_kind"] == "koopman" and manifest["summary"]["input_lag"] == 0.05
    np.testing.assert_array_equal(loaded.predict(held, horizon=1.0).measurements, predicted.measurements)


def test_fit_model_offers_the_shared_path_and_keeps_the_own_one_by_default() -> None:
    truth = InputPathModel("linear-test", {}, 0.05).fit()
    forced = _runs(truth, 2, samples=200)
    own, report = fit_model("koopman", [], forced, {"basis": "none"}, input_delay=0)
    assert own.kind == "koopman" and "input_lag" not in report
    shared, report = fit_model("koopman", [], forced, {"basis": "none"}, input_delay=1, input_path="shared")
    assert shared.kind == "input_path" and shared.input_delay_ == 1 and report["input_delay"] == 1
    assert all(key.startswith("d=1,") for key in report["scores_mm"])


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(
        ValueError, match=r"`input_lag` must be a finite number of seconds >= 0; received -0.1"
    ):
        InputPathModel("linear-test", {}, -0.1).fit()
    with pytest.raises(ValueError, match=r"`input_lag` must be a number of seconds >= 0; received 'fast'"):
        InputPathModel("linear-test", {}, "fast").fit()  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"`input_path` must be one of \['own', 'shared'\]; received 'mine'"):
        fit_model("koopman", [], [], input_path="mine")
    with pytest.raises(ValueError, match=r"`inner` must be a model kind other than 'input_path'"):
        InputPathModel("input_path").fit()
    with pytest.raises(ValueError, match=r"model kind must be one of .*; received 'spline'"):
        InputPathModel("spline").fit()
    forced = _runs(InputPathModel("linear-test", {}, 0.0).fit(), 2, samples=60)
    with pytest.raises(ValueError, match=r"`input_lag` must be 0 or at least half the sample period"):
        InputPathModel("polynomial-test", {}, 0.005).fit([], forced)
    with pytest.raises(ValueError, match=r"`input_lag` must be a finite number of seconds >= 0; received -1"):
        select_input_path("koopman", {"basis": "none"}, [], forced, lags=(0.0, -1))
