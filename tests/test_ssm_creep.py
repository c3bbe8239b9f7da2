"""Creep (slow input) states of the SSM model: recovery on a known system, interface, encoding.

The creep states ``c_i' = (g(u_s) - c_i) / tau_i`` (``g`` the scaled input features) act on the reduced
dynamics like the input itself: ``x' = r(x) + C_r g(a) + sum_i C_i c_i``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.datasets import Trajectory
from ssmpc.models import discretize
from ssmpc.models.ssm import SSMModel

DT = 0.025
OMEGA, ZETA = 2 * np.pi * 1.0, 0.05
GAIN, CREEP_GAIN, TAU = 1.0, 0.5, 10.0


def _oscillator_with_creep(
    p0: float, inputs: np.ndarray, creep_gain: float = CREEP_GAIN, substeps: int = 2
) -> np.ndarray:
    """p'' = -w^2 p - 2 z w p' + w^2 (GAIN u + creep_gain c), c' = (u - c) / TAU; inputs held per sample."""

    def f(s: np.ndarray, u: float) -> np.ndarray:
        p, v, c = s
        return np.array(
            [
                v,
                -(OMEGA**2) * p - 2 * ZETA * OMEGA * v + OMEGA**2 * (GAIN * u + creep_gain * c),
                (u - c) / TAU,
            ]
        )

    s = np.array([p0, 0.0, inputs[0]])
    h = DT / substeps
    out = np.empty(len(inputs))
    for k, u in enumerate(inputs):
        out[k] = s[0]
        for _ in range(substeps):
            k1 = f(s, u)
            k2 = f(s + 0.5 * h * k1, u)
            k3 = f(s + 0.5 * h * k2, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(s + h * k3, u))
    return out


def _trajectory(p: np.ndarray, inputs: np.ndarray | None, rng: np.random.Generator) -> Trajectory:
    return Trajectory(
        time=np.arange(len(p)) * DT,
        measurements=(p + rng.normal(0, 1e-4, len(p)))[:, None],
        inputs=None if inputs is None else inputs[:, None],
        measurement_names=("tip_x",),
        input_names=("u",) if inputs is not None else (),
    )


@pytest.fixture(scope="module")
def synthetic() -> tuple[list[Trajectory], list[Trajectory]]:
    rng = np.random.default_rng(0)
    n = int(8 / DT)
    decays = [_trajectory(_oscillator_with_creep(p0, np.zeros(n)), None, rng) for p0 in (1, -0.8, 0.5, -0.3)]
    # random input levels held 2-25 s: excites both the fast path and the 10 s creep
    levels, durations = rng.uniform(-1, 1, 40), rng.uniform(2, 25, 40)
    u = np.concatenate([np.full(int(d / DT), v) for v, d in zip(levels, durations, strict=True)])[
        : int(300 / DT)
    ]
    u[:40] = 0.0
    forced = [_trajectory(_oscillator_with_creep(0.0, u), u, rng)]
    return decays, forced


def test_known_creep_is_recovered(synthetic: tuple[list[Trajectory], list[Trajectory]]) -> None:
    decays, forced = synthetic
    model = SSMModel(
        n_state=2,
        order=1,
        alpha=1e-8,
        input_lag=0.0,
        input_features="linear",
        creep_grid=((2.0,), (10.0,), (50.0,)),
        decoder_order=1,
        encoder_order=1,
        equilibrium="zero",
    ).fit(decays, forced)
    # the time constant: the candidate with the true 10 s fits the forced run best
    np.testing.assert_array_equal(model.creep_time_constants_, [10.0])
    assert model.n_state_ == 3 and model.n_creep_ == 1
    costs = model.cv_["creep_costs"]
    assert costs[1] < 0.5 * min(costs[0], costs[2])
    # the gains: the fitted model's step response against the true one (fast part, creep, total)
    step = np.concatenate([np.zeros(1), np.full(int(150 / DT), 0.5)])  # from rest at u = 0
    truth = _oscillator_with_creep(0.0, step)
    predicted = model.decode(model.simulate(np.zeros(model.n_state_), step[:, None], DT))[:, 0]
    for t in (8.0, 20.0, 149.0):
        k = 1 + int(t / DT)
        assert predicted[k] == pytest.approx(truth[k], abs=0.02 * 0.5 * (GAIN + CREEP_GAIN))
    # the static gains themselves: x = -R1^-1 (C_r du + C_1 c) at rest, decoded (a linear decoder)
    decode = model.decoder_coefficients_[:, :2] / model.state_scale_[None, :]
    fast = -np.linalg.solve(model.linear_part_, model.control_matrix_[:, 0])  # per unit of u
    slow = -np.linalg.solve(model.linear_part_, model.creep_matrices_[0, :, 0]) / model.input_scale_[0]
    assert float((decode @ fast)[0]) == pytest.approx(GAIN, rel=0.03)
    assert float((decode @ slow)[0]) == pytest.approx(CREEP_GAIN, rel=0.03)


def _bank_model() -> SSMModel:
    """A plain linear SSM that chooses between no creep and the (2 s, 10 s) bank."""
    return SSMModel(
        n_state=2,
        order=1,
        alpha=1e-8,
        input_lag=0.0,
        input_features="linear",
        equilibrium="zero",
        creep_grid=((), (2.0, 10.0)),
    )


@pytest.mark.parametrize(("creep_gain", "chosen"), [(0.0, []), (CREEP_GAIN, [2.0, 10.0])])
def test_parsimony_keeps_the_plain_model_without_creep(
    synthetic: tuple[list[Trajectory], list[Trajectory]], creep_gain: float, chosen: list[float]
) -> None:
    """The same oscillator with and without creep, one forced run, candidates none or a bank that
    holds the true 10 s: the bank is added only when it lowers the run's cost by more than the
    parsimony margin (a factor 1.6; without creep it lowers it less, fitting noise and tiny errors)."""
    decays, forced = synthetic
    rng = np.random.default_rng(1)
    u = forced[0].inputs[:, 0]
    run = [_trajectory(_oscillator_with_creep(0.0, u, creep_gain=creep_gain), u, rng)]
    model = _bank_model().fit(decays, run)
    np.testing.assert_array_equal(model.creep_time_constants_, chosen)
    assert model.n_state_ == 2 + len(chosen)
    none, bank = model.cv_["creep_costs"]
    assert (bank > none / 1.6) if not chosen else (bank < 0.05 * none)


@pytest.mark.parametrize(("creep_gain", "chosen"), [(0.0, []), (CREEP_GAIN, [2.0, 10.0])])
def test_creep_is_chosen_on_held_out_runs_when_there_are_several(
    synthetic: tuple[list[Trajectory], list[Trajectory]], creep_gain: float, chosen: list[float]
) -> None:
    """With two or more forced runs the creep set is chosen by two-fold CV over the runs: the
    bank is kept only when it predicts the other runs better."""
    decays, forced = synthetic
    rng = np.random.default_rng(2)
    u = forced[0].inputs[:, 0]
    runs = [
        _trajectory(_oscillator_with_creep(0.0, part, creep_gain=creep_gain), part, rng)
        for part in (u[: len(u) // 2], -u[len(u) // 2 :])
    ]
    model = _bank_model().fit(decays, runs)
    np.testing.assert_array_equal(model.creep_time_constants_, chosen)
    none, bank = model.cv_["creep_costs"]
    assert (bank > none / 1.05) if not chosen else (bank < 0.2 * none)


@pytest.fixture(scope="module")
def creep(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    decays, forced = real_data
    return SSMModel(
        n_state=4, order=1, alpha=1e-6, input_lag=0.1, input_features="abs", creep_time_constants=(1.0, 20.0)
    ).fit(decays[:6], forced[:1])


def _states(model: SSMModel, rng: np.random.Generator, batch: int) -> np.ndarray:
    chart = rng.normal(size=(batch, model.n_chart_)) * model.state_scale_ * 0.5
    return np.hstack([chart, rng.uniform(-0.5, 0.5, size=(batch, model.n_state_ - model.n_chart_))])


def test_layout_and_creep_rates(creep: SSMModel) -> None:
    assert (creep.n_chart_, creep.n_creep_, creep.n_state_) == (4, 8, 4 + 2 + 8)
    np.testing.assert_array_equal(creep.tracking_mask(), [1.0] * 4 + [0.0] * 10)
    rng = np.random.default_rng(0)
    x = _states(creep, rng, 3)
    u = rng.uniform(-600, 600, size=(3, 2))
    v = (u - creep.input_offset_) / creep.input_scale_
    g = np.hstack([v, np.sqrt(v**2 + 0.05**2) - 0.05])
    f = creep.rhs(x, u)
    np.testing.assert_allclose(f[:, 6:10], (g - x[:, 6:10]) / 1.0, rtol=1e-12)
    np.testing.assert_allclose(f[:, 10:], (g - x[:, 10:]) / 20.0, rtol=1e-12)
    summary = creep.summary()
    assert summary["creep_time_constants_s"] == [1.0, 20.0] and summary["n_creep"] == 8
    assert creep.fitted_config()["creep_time_constants"] == [1.0, 20.0]
    assert creep.creep_matrices_.shape == (2, 4, 4)


def test_creep_jacobians_match_finite_differences(creep: SSMModel) -> None:
    rng = np.random.default_rng(1)
    n = creep.n_state_
    x = _states(creep, rng, 4)
    u = rng.uniform(-600, 600, size=(4, 2))
    A, B = creep.rhs_jacobians(x, u)
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1e-6 * (creep.state_scale_[j] if j < 4 else 1.0)
        numeric = (creep.rhs(x + e, u) - creep.rhs(x - e, u)) / (2 * e[j])
        np.testing.assert_allclose(A[:, :, j], numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    numeric = np.stack([(creep.rhs(x, u + d) - creep.rhs(x, u - d)) / 2 for d in 1e-3 * np.eye(2)], -1) / 1e-3
    np.testing.assert_allclose(B, numeric, rtol=1e-5, atol=1e-9)
    f, A2, B2 = creep.rhs_and_jacobians(x, u)
    np.testing.assert_allclose(f, creep.rhs(x, u), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(A2, A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B2, B, rtol=1e-12, atol=1e-12)
    F, Ad, Bd = discretize(creep, 0.025).jacobians(x, u)
    assert Ad.shape == (4, n, n) and Bd.shape == (4, n, 2) and np.all(np.isfinite(F))


def test_creep_symbolic_rhs_matches_numeric(creep: SSMModel) -> None:
    casadi = pytest.importorskip("casadi", reason="casadi is an optional test dependency")
    n = creep.n_state_
    xs, us = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    fun = casadi.Function("f", [xs, us], [creep.rhs_symbolic(xs, us)])
    rng = np.random.default_rng(2)
    x = _states(creep, rng, 3)
    u = rng.uniform(-600, 600, size=(3, 2))
    for k in range(3):
        np.testing.assert_allclose(
            np.array(fun(x[k], u[k])).ravel(), creep.rhs(x[k], u[k]), rtol=1e-10, atol=1e-10
        )


def test_creep_states_from_the_input_history(
    creep: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    history = real_data[1][0].inputs[200:500]
    full = creep.creep_states(history)
    # carried forward one input at a time (what a controller with a short history does)
    c = creep.creep_states(history[:1])
    for u in history[1:]:
        c = creep.creep_states(u[None], initial=c)
    np.testing.assert_allclose(c, full, rtol=1e-10, atol=1e-12)
    # a constant history leaves the creep states at rest on the input features
    rest = creep.creep_states(np.full((5, 2), 300.0))
    v = (300.0 - creep.input_offset_) / creep.input_scale_
    np.testing.assert_allclose(rest, np.tile(np.hstack([v, np.sqrt(v**2 + 0.05**2) - 0.05]), 2), rtol=1e-12)
    # one step of a step input: c = (1 - exp(-dt / tau)) g
    step = creep.creep_states(np.vstack([np.zeros((3, 2)), np.full((1, 2), 600.0)]))
    v = 600.0 / creep.input_scale_
    expected = np.concatenate(
        [(1 - np.exp(-creep.dt_ / t)) * np.hstack([v, np.sqrt(v**2 + 0.05**2) - 0.05]) for t in (1, 20)]
    )
    np.testing.assert_allclose(step, expected, rtol=1e-9)
    # the same as the discrete model's own creep rows
    z = real_data[1][0].measurements[498:500]
    x = creep.encode(z, inputs=history)
    np.testing.assert_allclose(x[6:], full)
    np.testing.assert_allclose(x[4:6], creep.lag_states(history))
    given_creep = creep.encode(z, inputs=history[-80:], creep=full)  # the lag has settled in 2 s
    np.testing.assert_allclose(given_creep, x, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(given_creep[6:], full, rtol=1e-15)
    with pytest.raises(ValueError, match="`creep` must end with the 8 creep states"):
        creep.encode(z, inputs=history, creep=np.zeros(3))
    with pytest.raises(ValueError, match="`initial` must have shape"):
        creep.creep_states(history, initial=np.zeros(2))


def test_quasi_static_encoding_holds_the_state_at_rest(creep: SSMModel) -> None:
    """Without inputs the lag and creep states are those that hold the chart state at rest."""
    chart = creep.state_scale_ * np.array([0.2, -0.1, 0.05, 0.1])
    x = creep._with_lag_states(chart)
    np.testing.assert_allclose(x[6:10], x[10:])  # every creep state at rest on the same features
    u = creep.input_offset_ + x[4:6] * creep.input_scale_
    rate = creep.rhs(x, u)
    # the linear input terms are inverted exactly; the |v| terms are the residual
    assert np.linalg.norm(rate[4:]) < 1e-9
    assert np.all(np.isfinite(rate))


def test_prediction_with_creep_is_finite_and_restartable(
    creep: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    run = real_data[1][1].slice(0, 1200)
    whole = creep.predict(run)
    restarted = creep.predict(run, horizon=1.0)
    err_whole = np.mean(np.linalg.norm(whole.measurements - run.measurements, axis=1))
    err_restart = np.mean(np.linalg.norm(restarted.measurements - run.measurements, axis=1))
    assert np.isfinite(err_whole) and err_whole < 2.0
    assert err_restart < 2.0


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5), st.booleans()),
        min_size=1,
        max_size=4,
    )
)
def test_invalid_creep_time_constants_are_refused(taus: list) -> None:
    ok = all(not isinstance(v, bool) and np.isfinite(v) and v > 0 for v in taus) and len(
        {float(v) for v in taus}
    ) == len(taus)
    decay = Trajectory(
        time=np.arange(50) * DT,
        measurements=np.exp(-np.arange(50) * DT)[:, None],
        measurement_names=("tip_x",),
    )
    model = SSMModel(n_state=1, delays=0, order=1, alpha=1e-6, creep_time_constants=taus)
    if ok:
        model.fit([decay])  # no forced runs: nothing to fit them with, but the option is valid
        assert model.n_creep_ == 0
    else:
        with pytest.raises(ValueError, match="`creep_time_constants` must hold distinct"):
            model.fit([decay])


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("creep_time_constants", "auto", "`creep_time_constants` must be a sequence"),
        ("creep_grid", (), "`creep_grid` must hold at least one set"),
        ("creep_grid", ((1.0, 1.0),), "`creep_grid` must hold distinct"),
        ("input_features", "square", "`input_features` must be one of"),
    ],
)
def test_invalid_creep_options(field: str, value: object, message: str) -> None:
    decay = Trajectory(
        time=np.arange(50) * DT,
        measurements=np.exp(-np.arange(50) * DT)[:, None],
        measurement_names=("tip_x",),
    )
    with pytest.raises(ValueError, match=message):
        SSMModel(n_state=1, delays=0, order=1, alpha=1e-6, **{field: value}).fit([decay])
