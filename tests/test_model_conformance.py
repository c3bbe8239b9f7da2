"""Every registered model kind keeps the SurrogateModel contract the callers rely on.

For each entry of :data:`ssmpc.models.MODEL_KINDS`: fit on a slice of the bundled real data (with a
dead time), the fitted interface attributes, prediction, the model-file round trip, the
linearisation against finite differences and the symbolic (CasADi) dynamics, the carried memory
states, and one MPC step. A new kind must add a small configuration to ``CONFIGS``. The shared input
path (``input_path``, a 50 ms lag) is checked around every other kind: Koopman as its registry entry,
the SSM and CC as the extra entries of ``WRAPPED``; the full path (|u| features and creep filters
besides the lag) around every kind that can take them (Koopman, the SSM; CC cannot).
"""

from __future__ import annotations

import json
import warnings
from typing import Any

import numpy as np
import pytest

from ssmpc.closed_loop.settings import TrackingSettings, build_controller
from ssmpc.datasets import Trajectory
from ssmpc.models import MODEL_KINDS, discretize, load_model, save_model
from ssmpc.models.delay import fit_model

#: small, search-free configurations (seconds to fit)
CONFIGS: dict[str, dict[str, Any]] = {
    "ssm": {"n_state": 4, "order": 2, "alpha": 1e-3, "control_fit": "derivative"},
    "koopman": {"basis": "none"},
    "cc": {"refine": False},
}
CONFIGS["input_path"] = {"inner": "koopman", "inner_config": CONFIGS["koopman"], "input_lag": 0.05}
#: the shared input path around the other kinds (name -> the path's configuration)
_FULL = {"input_lag": 0.05, "input_features": "abs", "creep_time_constants": (0.5, 3.0)}
WRAPPED: dict[str, dict[str, Any]] = {
    "ssm+path": {"inner": "ssm", "inner_config": CONFIGS["ssm"], "input_lag": 0.05},
    "cc+path": {"inner": "cc", "inner_config": CONFIGS["cc"], "input_lag": 0.05},
    # the full path (the SSM's default input path)
    "koopman+path+creep": {"inner": "koopman", "inner_config": CONFIGS["koopman"], **_FULL},
    "ssm+path+creep": {"inner": "ssm", "inner_config": CONFIGS["ssm"], **_FULL},
}
DELAY = 1


def test_every_registered_kind_has_a_conformance_configuration() -> None:
    assert sorted(CONFIGS) == sorted(MODEL_KINDS), "add a small configuration for each new model kind"


@pytest.fixture(scope="module")
def data(real_data: tuple[list[Trajectory], list[Trajectory]]) -> tuple[list[Trajectory], list[Trajectory]]:
    decays, forced = real_data
    return decays[:3], [run.slice(0, 400) for run in forced[:2]]


@pytest.fixture(scope="module", params=[*sorted(MODEL_KINDS), *WRAPPED])
def fitted(request: pytest.FixtureRequest, data: tuple) -> Any:
    decays, forced = data
    if request.param in WRAPPED:
        model, report = fit_model("input_path", decays, forced, WRAPPED[request.param], input_delay=DELAY)
    else:
        # each registered kind as it is (the SSM's default input path is the shared one: WRAPPED)
        config = CONFIGS[request.param]
        model, report = fit_model(request.param, decays, forced, config, input_delay=DELAY, input_path="own")
        assert model.kind == request.param
    assert report["input_delay"] == DELAY
    if model.kind == "input_path":
        n_creep = 0 if request.param in ("input_path", "ssm+path", "cc+path") else 2 * 2 * model.n_input_
        assert model.n_lag_ == model.n_input_ and model.n_creep_ == n_creep
        assert model.n_state_ == model.inner_.n_state_ + model.n_input_ + n_creep
        n_features = model.n_input_ * (2 if n_creep else 1)  # the full path's: [u_s, |u_s|]
        assert model.inner_.n_input_ == len(model.virtual_input_names_) == n_features + n_creep
    return model


def test_fit_sets_the_interface_attributes(fitted: Any, data: tuple) -> None:
    _, forced = data
    assert fitted.kind in MODEL_KINDS and MODEL_KINDS[fitted.kind].endswith(type(fitted).__name__)
    assert fitted.input_delay_ == DELAY
    assert fitted.input_names_ == tuple(forced[0].input_names) and fitted.n_input_ == len(fitted.input_names_)
    assert fitted.measurement_names_ == tuple(forced[0].measurement_names)
    assert fitted.n_history_ >= 1 and fitted.n_state_ >= 1 and fitted.dt_ == pytest.approx(0.025, rel=0.01)
    rest = np.asarray(fitted.input_rest_)
    assert rest.shape == (fitted.n_input_,) and np.all(np.isfinite(rest))
    assert fitted.tracking_mask().shape == (fitted.n_state_,)
    summary = fitted.summary()
    assert summary["input_delay"] == DELAY and summary["input_rest"] == pytest.approx(rest.tolist())
    # a refit without a dead time resets it
    decays, forced = data
    again = type(fitted)(**fitted.get_config()).fit(decays, forced)
    assert again.input_delay_ == 0


def test_predict_and_file_round_trip(fitted: Any, data: tuple, tmp_path: Any) -> None:
    _, forced = data
    run = forced[1].slice(0, 120)
    predicted = fitted.predict(run, horizon=1.0)
    assert predicted.measurements.shape == run.measurements.shape
    assert np.all(np.isfinite(predicted.measurements))
    error = np.nanmean(np.linalg.norm(predicted.measurements - run.measurements, axis=1))
    spread = np.nanmean(np.linalg.norm(run.measurements - np.nanmean(run.measurements, axis=0), axis=1))
    assert error < 3 * spread + 1.0, f"{fitted.kind}: prediction error {error:.3g} mm, spread {spread:.3g} mm"
    path = save_model(tmp_path / f"{fitted.kind}.npz", fitted)
    loaded = load_model(path, kind=fitted.kind)
    assert type(loaded) is type(fitted)
    assert loaded.input_delay_ == fitted.input_delay_ and loaded.n_memory_ == fitted.n_memory_
    np.testing.assert_array_equal(loaded.input_rest_, fitted.input_rest_)
    assert json.dumps(loaded.summary(), sort_keys=True) == json.dumps(fitted.summary(), sort_keys=True)
    np.testing.assert_array_equal(loaded.predict(run, horizon=1.0).measurements, predicted.measurements)


def _state_and_input(model: Any, data: tuple) -> tuple[np.ndarray, np.ndarray]:
    _, forced = data
    run = forced[0]
    k = 60
    window = run.measurements[k - model.n_history_ + 1 : k + 1]
    x = model.encode(window, inputs=run.inputs[: k + 1])
    assert x.shape == (model.n_state_,) and np.all(np.isfinite(x))
    return x, run.inputs[k]


def test_linearisation_matches_finite_differences_and_the_symbolic_dynamics(fitted: Any, data: tuple) -> None:
    import casadi

    x, u = _state_and_input(fitted, data)
    discrete = discretize(fitted, fitted.dt_)
    F, A, B = discrete.jacobians(x, u)
    np.testing.assert_allclose(F, discrete.step(x, u), rtol=1e-10, atol=1e-10)
    for point, jacobian, shift in ((x, A, lambda e: (x + e, u)), (u, B, lambda e: (x, u + e))):
        h = 1e-6 * max(1.0, float(np.max(np.abs(point))))
        numeric = np.column_stack(
            [
                (discrete.step(*shift(h * e)) - discrete.step(*shift(-h * e))) / (2 * h)
                for e in np.eye(point.size)
            ]
        )
        scale = max(1.0, float(np.max(np.abs(numeric))))
        np.testing.assert_allclose(jacobian, numeric, atol=1e-5 * scale, err_msg=fitted.kind)
    xs, us = casadi.SX.sym("x", fitted.n_state_), casadi.SX.sym("u", fitted.n_input_)
    continuous = fitted.time_domain == "continuous"
    expression = fitted.rhs_symbolic(xs, us) if continuous else fitted.transition_symbolic(xs, us)
    symbolic = np.asarray(casadi.Function("f", [xs, us], [expression])(x, u), float).ravel()
    numeric_value = fitted.rhs(x, u) if continuous else fitted.transition(x, u)
    np.testing.assert_allclose(symbolic, numeric_value, rtol=1e-8, atol=1e-8, err_msg=fitted.kind)


def test_memory_states_are_carried_through_one_interface(fitted: Any, data: tuple) -> None:
    _, forced = data
    run = forced[0]
    window = run.measurements[60 - fitted.n_history_ + 1 : 61]
    history = run.inputs[:61]
    memory = fitted.memory_states(history[:-1])
    assert memory.shape == (fitted.n_memory_,)
    stepped = fitted.memory_states(history[-1:], initial=memory) if fitted.n_memory_ else memory
    np.testing.assert_allclose(stepped, fitted.memory_states(history), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        fitted.encode_with_memory(window, history, stepped), fitted.encode(window, inputs=history), atol=1e-9
    )
    if fitted.n_memory_ == 0:  # every kind on its own; the shared path with a lag alone
        assert fitted.kind != "input_path" or fitted.n_creep_ == 0
        with pytest.raises(ValueError, match="carries no memory states; received `memory` of shape"):
            fitted.encode_with_memory(window, history, np.ones(2))
    else:  # the shared path's creep states (with the lag states and any inner memory beside them)
        assert fitted.kind == "input_path" and fitted.n_creep_ > 0
        assert fitted.n_memory_ == fitted.inner_.n_memory_ + fitted.n_lag_ + fitted.n_creep_
        driven = fitted.encode(window, inputs=history)[fitted.n_inner_ :]
        np.testing.assert_allclose(stepped[-driven.size :], driven)


def test_one_mpc_step_stays_in_bounds_and_pulls_towards_the_rest_input(fitted: Any, data: tuple) -> None:
    _, forced = data
    run = forced[0]
    lower = np.min(run.inputs, axis=0)
    upper = np.max(run.inputs, axis=0)
    x_ref = fitted.encode_sequence(run.measurements[:80])
    x0, _ = _state_and_input(fitted, data)
    settings = TrackingSettings(horizon=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        controller = build_controller(fitted, settings, fitted.dt_, lower, upper, x_ref, x0)
        step = controller.step(x0, x_ref[:6])
    np.testing.assert_allclose(
        controller.problem.u_rest, np.clip(fitted.input_rest_, lower, upper), err_msg=fitted.kind
    )
    u = np.asarray(step.u, float)
    assert u.shape == (fitted.n_input_,) and np.all(np.isfinite(u))
    assert np.all(u >= lower - 1e-9) and np.all(u <= upper + 1e-9)
