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
    """The paper's model: C_r from the derivative residual."""
    decays, forced = real_data
    return SSMModel(n_state=4, order=2, alpha=1e-6, control_fit="derivative").fit(decays, forced[:1])


@pytest.fixture(scope="module")
def refined(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    """The default control fit: C_r refined on the forced run's simulation error."""
    decays, forced = real_data
    return SSMModel(n_state=4, order=2, alpha=1e-6).fit(decays, forced[:1])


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
    with pytest.raises(ValueError, match=r"`sample_period` must agree within 10 % .*; received periods from"):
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


def test_the_state_is_the_chart_and_the_inputs_act_directly(
    model: SSMModel, refined: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """No input states of its own (the shared input path supplies lag, |u| features and creep):
    ``x' = r(x) + C_r (u - u_rest)``, no memory, the inputs do not change the encoded state."""
    z = real_data[1][0].measurements[100:102]
    history = real_data[1][0].inputs[:102]
    for ssm in (model, refined):
        assert ssm.n_state_ == ssm.n_chart_ == 4 and ssm.n_memory_ == 0
        np.testing.assert_array_equal(ssm.tracking_mask(), np.ones(4))
        np.testing.assert_array_equal(ssm.encode(z, inputs=history), ssm.encode(z))
        x = ssm.encode(z)
        u = np.array([300.0, -200.0])
        np.testing.assert_allclose(
            ssm.rhs(x, u) - ssm.rhs(x, ssm.input_rest_), ssm.control_matrix_ @ (u - ssm.input_rest_)
        )
        assert "input_lag" not in ssm.get_config() and "creep_time_constants" not in ssm.fitted_config()


@pytest.mark.parametrize(
    "removed", ["input_lag", "input_lag_grid", "creep_time_constants", "creep_grid", "input_features"]
)
def test_the_former_input_options_are_gone(removed: str) -> None:
    with pytest.raises(TypeError, match=removed):
        SSMModel(**{removed: 0.0})


@pytest.mark.parametrize("which", ["model", "refined"])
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


def test_prediction_checks_its_trajectory_like_every_model(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """The SSM's prediction refuses what predict_trajectory refuses, in its words."""
    run = real_data[1][0]
    bad = {
        "trajectory channels must match": run.replace(measurement_names=("a", "b", "c")),
        "the model.s 2 inputs": run.replace(inputs=run.inputs[:, :1], input_names=("u0",)),
        "trajectory needs more than 2 samples to predict; received 2": run.slice(0, 2),
        "prediction needs uniformly sampled data": run.replace(time=run.time**1.01),
    }
    for message, trajectory in bad.items():
        with pytest.raises(ValueError, match=message):
            model.predict(trajectory)
