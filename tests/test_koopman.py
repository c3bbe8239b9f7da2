"""Linear Koopman model (ssmpc.models.koopman)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.datasets import TIP_CHANNELS, Trajectory
from ssmpc.models import NotFittedError, discretize, load_model, prediction_errors, save_model
from ssmpc.models.koopman import FourierLiftingFn, KoopmanModel, fourier_features

INPUTS = ("tension_y_pos", "tension_z_pos", "tension_y_neg")
A_TRUE = np.array([[0.95, 0.10, 0.00], [-0.10, 0.93, 0.02], [0.01, 0.00, 0.90]])
B_TRUE = np.array(
    [[0.20, 0.00, 0.01], [0.05, 0.30, 0.0], [0.00, -0.10, 0.2]]
)  # full rank, so delayed outputs are not collinear


def linear_runs(n_runs: int = 3, samples: int = 300, seed: int = 0) -> list[Trajectory]:
    """Forced runs of the known linear system y+ = A y + B u (3 channels, 3 inputs)."""
    rng = np.random.default_rng(seed)
    runs = []
    for r in range(n_runs):
        u = rng.normal(size=(samples, 3)) * [1.5, 0.7, 1.0] + [0.3, -0.2, 0.0]
        y = np.zeros((samples, 3))
        y[0] = rng.normal(size=3) * 3
        for k in range(samples - 1):
            y[k + 1] = A_TRUE @ y[k] + B_TRUE @ u[k]
        runs.append(
            Trajectory(
                time=0.01 * np.arange(samples),
                measurements=y,
                inputs=u,
                measurement_names=TIP_CHANNELS,
                input_names=INPUTS,
                metadata={"kind": "forced", "name": f"run{r}"},
            )
        )
    return runs


@pytest.mark.parametrize(
    "config", [dict(), dict(basis="none"), dict(delays=1, dimension=12), dict(basis="rbf")]
)
def test_fit_recovers_a_and_b_of_a_linear_system(config: dict) -> None:
    model = KoopmanModel(alpha=0.0, **config).fit([], linear_runs())
    n = 3
    A, B = model.A_, model.B_ / model.u_scale_  # B in physical input units
    np.testing.assert_allclose(A[:n, :n], A_TRUE, atol=1e-8)
    np.testing.assert_allclose(A[:n, n:], 0.0, atol=1e-8)
    np.testing.assert_allclose(B[:n], B_TRUE, atol=1e-8)
    # the constant is propagated exactly and the offset column of the outputs is zero
    np.testing.assert_array_equal(A[-1], np.eye(model.n_state_)[-1])
    assert model.summary()["one_step_rmse_mm"] < 1e-8


def test_default_is_ten_dimensional_fourier_and_reported() -> None:
    model = KoopmanModel().fit([], linear_runs(1))
    summary = model.summary()
    assert (summary["basis"], summary["dimension"], summary["n_basis_functions"]) == ("fourier", 10, 6)
    assert model.n_state_ == 10 and model.n_history_ == 1 and model.time_domain == "discrete"
    six = [
        t.replace(
            measurements=np.hstack([t.measurements, t.measurements - [1.0, 0, 0]]),
            measurement_names=TIP_CHANNELS + ("tip2_x", "tip2_y", "tip2_z"),
        )
        for t in linear_runs(1)
    ]
    assert KoopmanModel().fit([], six).summary()["n_basis_functions"] == 3  # 6 outputs + 3 + constant


@pytest.mark.parametrize(
    "config",
    [
        dict(),
        dict(delays=2, dimension=14),
        dict(basis="polynomial", delays=1),
        dict(basis="rbf", delays=1, dimension=9),
    ],
)
def test_numpy_lifting_matches_pykoop(config: dict) -> None:
    model = KoopmanModel(**config).fit([], linear_runs())
    y = linear_runs(1, seed=5)[0].measurements[:40]
    d = model.delays
    ours = np.stack([model.encode(y[k - d : k + 1]) for k in range(d, 40)])
    theirs = model._pipeline_.lift_state(y, episode_feature=False)
    np.testing.assert_allclose(ours, theirs, atol=1e-12)
    np.testing.assert_array_equal(model.decode(ours), y[d:])  # C = [I 0]


def test_transition_jacobians_and_casadi_agree() -> None:
    casadi = pytest.importorskip("casadi")
    model = KoopmanModel().fit([], linear_runs())
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=(5, model.n_state_)), rng.normal(size=(5, 3))
    A, B = model.transition_jacobians(x, u)
    assert A.shape == (5, 10, 10) and B.shape == (5, 10, 3)
    np.testing.assert_allclose(
        model.transition(x, u),
        np.einsum("bij,bj->bi", A, x) + np.einsum("bij,bj->bi", B, u) - B[0] @ model.u_rest_,
        atol=1e-12,
    )
    xs, us = casadi.MX.sym("x", 10), casadi.MX.sym("u", 3)
    f = casadi.Function("f", [xs, us], [model.transition_symbolic(xs, us)])
    np.testing.assert_allclose(np.asarray(f(x[0], u[0])).ravel(), model.transition(x[0], u[0]), atol=1e-12)
    step = discretize(model, model.dt_)
    assert step.method == "exact"
    with pytest.raises(ValueError, match="sample period"):
        discretize(model, 2 * model.dt_)


@pytest.mark.parametrize(
    "config", [dict(), dict(basis="polynomial"), dict(basis="rbf", delays=1, dimension=8)]
)
def test_save_load_round_trip(tmp_path: Path, config: dict) -> None:
    runs = linear_runs()
    model = KoopmanModel(**config).fit([], runs[:2])
    path = save_model(tmp_path / "koopman.npz", model)
    loaded = load_model(path, kind="koopman")
    assert loaded.get_config() == model.get_config() and loaded.summary() == model.summary()
    np.testing.assert_array_equal(loaded.predict(runs[2]).measurements, model.predict(runs[2]).measurements)


def test_rest_input_comes_from_the_decays() -> None:
    runs = linear_runs()
    rest = np.array([2.0, 1.0, 0.5])
    decay = runs[0].replace(inputs=np.tile(rest, (runs[0].n_samples, 1)), metadata={"kind": "decay"})
    model = KoopmanModel().fit([decay], runs[1:])
    np.testing.assert_allclose(model.u_rest_, rest)
    assert np.all(model.u_scale_ > 0.5)  # scaled to O(1)
    z = model.encode(runs[0].measurements[:1])
    np.testing.assert_allclose(model.transition(z, rest), z @ model.A_.T, atol=1e-12)


def test_nan_samples_split_the_training_runs() -> None:
    runs = linear_runs()
    y = np.array(runs[0].measurements)
    y[100] = np.nan
    model = KoopmanModel(alpha=0.0, basis="none").fit([], [runs[0].replace(measurements=y), *runs[1:]])
    np.testing.assert_allclose(model.A_[:3, :3], A_TRUE, atol=1e-8)


def test_clear_errors() -> None:
    runs = linear_runs(1)
    with pytest.raises(ValueError, match="`basis` must be one of"):
        KoopmanModel(basis="chebyshev").fit([], runs)
    with pytest.raises(ValueError, match="`dimension` must be at least 4"):
        KoopmanModel(dimension=3).fit([], runs)
    with pytest.raises(ValueError, match="`dimension` must be None .* for basis .polynomial."):
        KoopmanModel(basis="polynomial", dimension=11).fit([], runs)
    with pytest.raises(ValueError, match="at least one trajectory"):
        KoopmanModel().fit([], [])
    with pytest.raises(TypeError, match="`forced` must be a sequence of Trajectory"):
        KoopmanModel().fit([], runs[0])
    with pytest.raises(ValueError, match="must have inputs"):
        KoopmanModel().fit([], [runs[0].replace(inputs=None, input_names=())])
    with pytest.raises(ValueError, match="channels"):
        KoopmanModel().fit([runs[0].select(["tip_x", "tip_y"])], runs)
    with pytest.raises(NotFittedError):
        KoopmanModel().encode(np.zeros((1, 3)))
    model = KoopmanModel(delays=1, dimension=8).fit([], runs)
    with pytest.raises(ValueError, match=r"`window` must have shape \(2, 3\)"):
        model.encode(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="finite"):
        model.encode(np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="last axis of length 3"):
        model.transition(np.zeros(8), np.zeros(2))


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(["delays", "alpha", "l1", "fourier_frequency", "rbf_shape", "polynomial_order"]),
    value=st.one_of(st.integers(-5, -1), st.floats(-1e3, -1e-6), st.just(float("nan")), st.text(max_size=3)),
)
def test_invalid_hyper_parameters_name_the_field(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"`{name}`"):
        KoopmanModel(**{name: value}).fit([], linear_runs(1, samples=20))


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(0, 9),
    frequency=st.floats(0.1, 5.0),
    data=st.lists(st.floats(-50, 50), min_size=12, max_size=12),
)
def test_fourier_lifting_is_deterministic_and_bounded(n: int, frequency: float, data: list[float]) -> None:
    X = np.array(data).reshape(4, 3) + np.arange(12).reshape(4, 3)
    fn = FourierLiftingFn(n_functions=n, frequency=frequency).fit(X)
    lifted = fn.transform(X)
    assert lifted.shape == (4, 3 + n)
    np.testing.assert_array_equal(lifted[:, :3], X)
    assert np.all(np.abs(lifted[:, 3:]) <= 1.0)
    np.testing.assert_array_equal(
        lifted, FourierLiftingFn(n_functions=n, frequency=frequency).fit(X).transform(X)
    )
    np.testing.assert_array_equal(lifted[:, 3:], fourier_features(X, fn.centre_, fn.weights_, n))


@pytest.mark.parametrize("train, test", [(0, 1), (1, 0)])
def test_real_data_held_out_run(
    real_data: tuple[list[Trajectory], list[Trajectory]], train: int, test: int
) -> None:
    decays, forced = real_data
    model = KoopmanModel().fit(decays, [forced[train]])
    errors = prediction_errors([forced[test]], [model.predict(forced[test])], skip=1)
    # measured: 1.08 mm / 7.6 % (train 0) and 0.87 mm / 7.8 % (train 1); a one-delay ARX gets ~1 mm
    assert errors["mean_error_mm"] < 1.3
    assert errors["nmte_percent"] < 9.0
    assert model.summary()["spectral_radius"] < 1.0
