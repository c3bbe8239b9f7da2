"""The SSM model's SurrogateModel interface: batched rhs/Jacobians, CasADi rhs, encoders, checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.datasets import Trajectory
from ssmpc.models import discretize
from ssmpc.models.base import NotFittedError
from ssmpc.models.ssm import SSMModel, delay_embed


@pytest.fixture(scope="module")
def model(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    """The paper's model: no input lag, C_r from the derivative residual."""
    decays, forced = real_data
    return SSMModel(n_state=4, order=2, alpha=1e-6, input_lag=0.0, control_fit="derivative").fit(
        decays, forced[:1]
    )


@pytest.fixture(scope="module")
def lagged(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    decays, forced = real_data
    # the lag alone (no creep states, linear C_r u): the automatic choices would add both here
    return SSMModel(
        n_state=4, order=2, alpha=1e-6, input_lag=0.1, creep_time_constants=(), input_features="linear"
    ).fit(decays, forced[:1])


def test_dimensions_and_offsets(model: SSMModel) -> None:
    assert (model.n_state_, model.n_input_, model.n_history_) == (4, 2, 2)
    assert model.measurement_names_ == ("tip_x", "tip_y", "tip_z")
    assert model.input_names_ == ("y_motor_cmd", "z_motor_cmd")
    np.testing.assert_allclose(model.equilibrium_, 0.0, atol=0.05)  # the decays end near the origin
    np.testing.assert_allclose(model.input_offset_, 0.0)  # decays without inputs: rest input zero
    assert abs(model.dt_ - 0.025) < 0.001


def test_rhs_is_batched_and_consistent(model: SSMModel) -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 20, 4)) * model.state_scale_ * 0.5
    u = rng.uniform(-800, 800, size=(7, 20, 2))
    f = model.rhs(x, u)
    assert f.shape == (7, 20, 4)
    np.testing.assert_allclose(f[3, 5], model.rhs(x[3, 5], u[3, 5]), rtol=1e-12, atol=1e-12)
    # one input for a whole batch of states broadcasts
    np.testing.assert_allclose(model.rhs(x[0], u[0, 0]), model.rhs(x[0], np.repeat(u[:1, 0], 20, axis=0)))
    # x' = R1 x + C_r (u - u_rest) near the origin
    small = 1e-6 * model.state_scale_
    np.testing.assert_allclose(
        model.rhs(small, np.zeros(2)), model.linear_part_ @ small, rtol=1e-4, atol=1e-12
    )


def test_jacobians_match_finite_differences(model: SSMModel) -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 4)) * model.state_scale_ * 0.5
    u = rng.uniform(-500, 500, size=(5, 2))
    A, B = model.rhs_jacobians(x, u)
    assert A.shape == (5, 4, 4) and B.shape == (5, 4, 2)
    for j in range(4):
        h = 1e-6 * model.state_scale_[j]
        e = np.zeros(4)
        e[j] = h
        numeric = (model.rhs(x + e, u) - model.rhs(x - e, u)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1.0
        numeric = (model.rhs(x, u + e) - model.rhs(x, u - e)) / 2.0
        np.testing.assert_allclose(B[:, :, j], numeric, rtol=1e-8, atol=1e-12)
    # the discretisation the MPC uses works on top of them
    F, Ad, Bd = discretize(model, 0.025).jacobians(x, u)
    assert Ad.shape == (5, 4, 4) and Bd.shape == (5, 4, 2) and np.all(np.isfinite(F))


def test_symbolic_rhs_matches_numeric(model: SSMModel) -> None:
    casadi = pytest.importorskip("casadi", reason="casadi is an optional test dependency")
    xs, us = casadi.SX.sym("x", 4), casadi.SX.sym("u", 2)
    f = casadi.Function("f", [xs, us], [model.rhs_symbolic(xs, us)])
    x = np.array([0.3, -0.2, 0.1, 0.05]) * model.state_scale_
    u = np.array([300.0, -200.0])
    np.testing.assert_allclose(np.array(f(x, u)).ravel(), model.rhs(x, u), rtol=1e-10, atol=1e-10)
    jac = casadi.Function("j", [xs, us], [casadi.jacobian(model.rhs_symbolic(xs, us), xs)])
    np.testing.assert_allclose(np.array(jac(x, u)), model.rhs_jacobians(x, u)[0], rtol=1e-9, atol=1e-9)


def test_twenty_stage_rhs_and_jacobians_are_one_batched_call(model: SSMModel) -> None:
    """The MPC's 20 stages in one vectorised call equal the stage-by-stage values (what makes the
    call cheap; its time, ~0.08 ms, is a benchmark figure: benchmarks/bench_model_eval.py)."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=(20, 4)) * 0.1 * model.state_scale_
    u = rng.uniform(-800, 800, size=(20, 2))
    f = model.rhs(x, u)
    A, B = model.rhs_jacobians(x, u)
    f2, A2, B2 = model.rhs_and_jacobians(x, u)
    assert f.shape == (20, 4) and A.shape == (20, 4, 4) and B.shape == (20, 4, 2)
    for ours, combined in ((f, f2), (A, A2), (B, B2)):
        np.testing.assert_allclose(combined, ours, rtol=1e-12, atol=0)
    for k in range(20):
        A_k, B_k = model.rhs_jacobians(x[k], u[k])
        np.testing.assert_allclose(f[k], model.rhs(x[k], u[k]), rtol=1e-12, atol=1e-12 * np.abs(f).max())
        np.testing.assert_allclose(A[k], A_k, rtol=1e-12, atol=1e-12 * np.abs(A).max())
        np.testing.assert_allclose(B[k], B_k, rtol=1e-12, atol=1e-12 * np.abs(B).max())


def test_encoders(model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    decays, forced = real_data
    z = forced[0].measurements[:400]
    by_embedding = model._chart(delay_embed(z, 1))
    # encode() on a window is the causal delay embedding
    np.testing.assert_allclose(model.encode(z[10:12]), by_embedding[10], rtol=1e-12)
    np.testing.assert_allclose(model.encode(np.stack([z[10:12], z[20:22]])), by_embedding[[10, 20]])
    # encode_sequence with the embedding: the first sample repeats the first measurement
    emb = SSMModel(**{**model.get_config(), "reference_encoder": "embedding"})
    emb.load_fitted(*model.fitted_arrays())
    seq = emb.encode_sequence(z)
    assert seq.shape == (400, 4)
    np.testing.assert_allclose(seq[1:], by_embedding, rtol=1e-12)
    np.testing.assert_allclose(seq[0], model.encode(np.stack([z[0], z[0]])))
    # v_z (the default reference encoder): a static map from the current measurement
    vz = model.encode_sequence(z)
    np.testing.assert_allclose(vz, model.encode_measurement(z))
    # decode(v_z(z)) reproduces slowly moving positions to a fraction of their range
    slow = forced[0].measurements[::8]
    error = np.linalg.norm(model.decode(model.encode_measurement(slow)) - slow, axis=1)
    assert np.mean(error) < 0.1 * np.max(np.linalg.norm(slow, axis=1))
    with pytest.raises(ValueError, match=r"`window` must be \(\.\.\., 2, 3\)"):
        model.encode(z[:3])
    with pytest.raises(ValueError, match="`z` must end with the 3 channels"):
        model.encode_measurement(z[:, :2])


def test_unfitted_model_raises() -> None:
    with pytest.raises(NotFittedError, match="not fitted"):
        SSMModel().rhs(np.zeros(3), np.zeros(0))


def _decay(channels: int = 3, samples: int = 80, period: float = 0.025) -> Trajectory:
    t = np.arange(samples) * period
    q = np.exp(-2 * t)[:, None] * np.cos(20 * t)[:, None] * np.linspace(1, 2, channels)[None]
    return Trajectory(t, q, metadata={"kind": "decay"})


def test_data_are_checked() -> None:
    with pytest.raises(ValueError, match="`decays` must hold at least one trajectory"):
        SSMModel().fit([])
    with pytest.raises(TypeError, match=r"`decays\[0\]` must be a Trajectory; received ndarray"):
        SSMModel().fit([np.zeros((10, 3))])
    with pytest.raises(ValueError, match=r"`decays\[1\]` channels must be"):
        SSMModel(n_state=2).fit([_decay(3), _decay(2)])
    with pytest.raises(ValueError, match=r"`forced\[0\]` must have inputs"):
        SSMModel(n_state=2).fit([_decay()], [_decay()])
    with pytest.raises(
        ValueError, match=r"`sample_period` must agree within 10 % .*; received periods from"
    ):
        SSMModel(n_state=2).fit([_decay(), _decay(period=0.01)])
    with pytest.raises(ValueError, match="`n_state` must be <= the embedding dimension 6"):
        SSMModel(n_state=7).fit([_decay()])


@settings(max_examples=40, deadline=None)
@given(
    field=st.sampled_from(["delays", "order", "decoder_order", "encoder_order", "equilibrium_samples"]),
    value=st.one_of(
        st.integers(-5, -1), st.floats(0.5, 3.5), st.text(max_size=3), st.just(True), st.integers(8, 50)
    ),
)
def test_invalid_hyper_parameters_name_the_field(field: str, value: object) -> None:
    if (
        field in ("delays", "equilibrium_samples")
        and isinstance(value, int)
        and not isinstance(value, bool)
        and value >= 8
    ):
        return  # large values are valid for these
    if field == "order" and value == "cv":
        return
    with pytest.raises(ValueError, match=f"`{field}` must be"):
        SSMModel(**{field: value}).fit([_decay()])


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("n_state", "auto", "`n_state` must be an integer >= 1, 'svd' or 'cv'; received 'auto'"),
        ("derivative", "spline", "`derivative` must be one of"),
        ("reference_encoder", "vx", "`reference_encoder` must be one of"),
        ("control_fit", "magic", "`control_fit` must be one of"),
        ("alpha", -1.0, "`alpha` must be a finite number >= 0; received -1.0"),
        ("energy", 0.0, "`energy` must be a number in \\(0, 1\\]"),
        ("alpha_grid", [], "`alpha_grid` must hold at least one value"),
        ("equilibrium", "mean", "`equilibrium` must be one of"),
    ],
)
def test_invalid_options_list_the_allowed_values(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SSMModel(**{field: value}).fit([_decay()])


def _lagged_states(model: SSMModel, rng: np.random.Generator, batch: int) -> np.ndarray:
    chart = rng.normal(size=(batch, model.n_chart_)) * model.state_scale_ * 0.5
    return np.hstack([chart, rng.uniform(-0.5, 0.5, size=(batch, model.n_input_))])


def test_input_lag_states(lagged: SSMModel) -> None:
    assert (lagged.n_chart_, lagged.n_state_, lagged.input_lag_) == (4, 6, 0.1)
    rng = np.random.default_rng(2)
    x = _lagged_states(lagged, rng, 5)
    u = rng.uniform(-500, 500, size=(5, 2))
    f = lagged.rhs(x, u)
    assert f.shape == (5, 6)
    # the lag states relax to the scaled input deviation with time constant 0.1 s
    np.testing.assert_allclose(f[:, 4:], ((u - lagged.input_offset_) / lagged.input_scale_ - x[:, 4:]) / 0.1)
    A, B = lagged.rhs_jacobians(x, u)
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-6 * (lagged.state_scale_[j] if j < 4 else 1.0)
        numeric = (lagged.rhs(x + e, u) - lagged.rhs(x - e, u)) / (2 * e[j])
        np.testing.assert_allclose(A[:, :, j], numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    numeric = np.stack([(lagged.rhs(x, u + d) - lagged.rhs(x, u - d)) / 2 for d in np.eye(2)], axis=-1)
    np.testing.assert_allclose(B, numeric, rtol=1e-8, atol=1e-12)
    casadi = pytest.importorskip("casadi", reason="casadi is an optional test dependency")
    xs, us = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    fun = casadi.Function("f", [xs, us], [lagged.rhs_symbolic(xs, us)])
    np.testing.assert_allclose(np.array(fun(x[0], u[0])).ravel(), f[0], rtol=1e-10, atol=1e-10)


def test_lag_states_from_known_inputs(
    lagged: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    history = np.vstack([np.zeros((40, 2)), np.full((1, 2), 600.0)])
    a = lagged.lag_states(history)
    # one sample of a step: a = (1 - exp(-dt / tau)) * step (scaled)
    expected = (1 - np.exp(-lagged.dt_ / 0.1)) * 600.0 / lagged.input_scale_
    np.testing.assert_allclose(a, expected, rtol=1e-12)
    z = real_data[1][0].measurements[100:102]
    x = lagged.encode(z, inputs=history)
    np.testing.assert_allclose(x[4:], a)
    np.testing.assert_allclose(x[:4], lagged.encode(z)[:4])
    # a free decay (no inputs) is predicted with the lag states at rest: same as the unlagged chart
    decay = real_data[0][0]
    predicted = lagged.predict(decay)
    assert np.all(np.isfinite(predicted.measurements))
    error = np.mean(np.linalg.norm(predicted.measurements - decay.measurements, axis=1))
    assert error < 1.0


@pytest.mark.parametrize("lag", [0.0, 0.1])
def test_abs_input_features_jacobians_and_symbolic(
    real_data: tuple[list[Trajectory], list[Trajectory]], lag: float
) -> None:
    decays, forced = real_data
    model = SSMModel(
        n_state=4, order=1, alpha=1e-6, input_lag=lag, input_features="abs", creep_time_constants=()
    ).fit(decays, forced[:1])
    assert model.control_coefficients_.shape == (4, 4) and model.control_matrix_.shape == (4, 2)
    rng = np.random.default_rng(3)
    n = model.n_state_
    x = np.hstack([rng.normal(size=(4, 4)) * model.state_scale_ * 0.5, rng.uniform(-0.5, 0.5, (4, n - 4))])
    u = rng.uniform(-600, 600, size=(4, 2))
    A, B = model.rhs_jacobians(x, u)
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1e-6 * (model.state_scale_[j] if j < 4 else 1.0)
        numeric = (model.rhs(x + e, u) - model.rhs(x - e, u)) / (2 * e[j])
        np.testing.assert_allclose(A[:, :, j], numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    numeric = np.stack([(model.rhs(x, u + d) - model.rhs(x, u - d)) / 2 for d in 1e-3 * np.eye(2)], -1) / 1e-3
    np.testing.assert_allclose(B, numeric, rtol=1e-5, atol=1e-9)
    casadi = pytest.importorskip("casadi", reason="casadi is an optional test dependency")
    xs, us = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    fun = casadi.Function("f", [xs, us], [model.rhs_symbolic(xs, us)])
    np.testing.assert_allclose(
        np.array(fun(x[1], u[1])).ravel(), model.rhs(x[1], u[1]), rtol=1e-10, atol=1e-10
    )


@pytest.mark.parametrize("which", ["model", "lagged"])
def test_fused_rhs_and_jacobians_equal_the_separate_calls(which: str, request: pytest.FixtureRequest) -> None:
    ssm = request.getfixturevalue(which)
    rng = np.random.default_rng(3)
    x = rng.normal(size=(7, ssm.n_state_))
    u = ssm.input_offset_ + rng.normal(size=(7, ssm.n_input_)) * 100.0
    f, A, B = ssm.rhs_and_jacobians(x, u)
    A2, B2 = ssm.rhs_jacobians(x, u)
    np.testing.assert_allclose(f, ssm.rhs(x, u), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(A, A2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B, B2, rtol=1e-12, atol=1e-12)


def test_lagged_prediction_checks_its_trajectory_like_every_model(
    model: SSMModel, lagged: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """The lag states' own prediction path refuses what predict_trajectory refuses, in its words."""
    run = real_data[1][0]
    bad = {
        "trajectory channels must match": run.replace(measurement_names=("a", "b", "c")),
        "the model.s 2 inputs": run.replace(inputs=run.inputs[:, :1], input_names=("u0",)),
        "trajectory needs more than 2 samples to predict; received 2": run.slice(0, 2),
        "prediction needs uniformly sampled data": run.replace(time=run.time**1.01),
    }
    for message, trajectory in bad.items():
        for ssm in (model, lagged):
            with pytest.raises(ValueError, match=message):
                ssm.predict(trajectory)
