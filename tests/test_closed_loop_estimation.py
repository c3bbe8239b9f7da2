"""State estimation for the closed loop: the EKF observer, the reference shift, the new settings."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.closed_loop.estimation import (
    EncoderEstimator,
    ModelObserver,
    decode_jacobian,
    reference_shift_matrix,
)
from ssmpc.closed_loop.loop import run_closed_loop
from ssmpc.closed_loop.settings import TrackingSettings, build_controller
from ssmpc.models import discretize
from ssmpc.models.base import SurrogateModel


class LinearModel(SurrogateModel):
    """x+ = A x + B u (discrete), z = C x + z0; encoder z -> pinv(C)(z - z0) on the latest sample."""

    kind = "linear-test"
    time_domain = "discrete"

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, z0: np.ndarray, dt: float = 0.025):
        self.A, self.B, self.C, self.z0, self.dt = A, B, C, z0, dt

    def _fit(self, decays, forced=()):  # noqa: ANN001, ANN201
        raise TypeError("this test model is built from known matrices (set_fitted), not fitted")

    def set_fitted(self) -> LinearModel:
        self.n_state_, self.n_input_ = self.A.shape[0], self.B.shape[1]
        self.n_history_, self.dt_ = 1, self.dt
        self.measurement_names_ = ("tip_x", "tip_y", "tip_z")[: self.C.shape[0]]
        self.input_names_ = tuple(f"u{i}" for i in range(self.B.shape[1]))
        self.input_rest_ = np.zeros(self.B.shape[1])
        return self

    def transition(self, x, u):  # noqa: ANN001, ANN201
        return np.asarray(x) @ self.A.T + np.asarray(u) @ self.B.T

    def transition_jacobians(self, x, u):  # noqa: ANN001, ANN201
        batch = np.asarray(x).shape[:-1]
        return (
            np.broadcast_to(self.A, batch + self.A.shape).copy(),
            np.broadcast_to(self.B, batch + self.B.shape).copy(),
        )

    def encode(self, window, inputs=None):  # noqa: ANN001, ANN201
        return np.linalg.pinv(self.C) @ (np.asarray(window, float)[-1] - self.z0)

    def tracking_mask(self) -> np.ndarray:
        return (np.abs(self.C).sum(axis=0) > 0).astype(float)  # the measured coordinates

    def decode(self, x):  # noqa: ANN001, ANN201
        return np.asarray(x) @ self.C.T + self.z0

    def get_config(self):  # noqa: ANN201
        return {}

    def fitted_arrays(self):  # noqa: ANN201
        return {}, {}

    def load_fitted(self, values, arrays):  # noqa: ANN001, ANN201
        pass


def oscillator(axes: int = 1) -> LinearModel:
    """Damped oscillators (position, velocity per axis), one input each, measured by position."""
    dt, w, zeta = 0.025, 2 * math.pi * 2.0, 0.3
    Ac = np.array([[0.0, 1.0], [-(w**2), -2 * zeta * w]])
    A = np.kron(np.eye(axes), np.eye(2) + dt * Ac)
    B = np.kron(np.eye(axes), dt * np.array([[0.0], [w**2]]))
    C = np.kron(np.eye(axes), np.array([[1.0, 0.0]]))
    return LinearModel(A, B, C, np.zeros(axes)).set_fitted()


class LinearPlant:
    """The oscillator as a plant with white measurement noise and an optional output bias."""

    sample_period = 0.025

    def __init__(self, model: LinearModel, noise: float = 0.0, bias: float = 0.0) -> None:
        self.model, self.noise, self.bias = model, noise, bias
        self.measurement_names = model.measurement_names_
        self.input_names = model.input_names_
        self.input_lower = np.full(model.n_input_, -5.0)
        self.input_upper = np.full(model.n_input_, 5.0)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros(self.model.n_state_)
        return self.true_measurement() + self.noise * self.rng.normal(size=len(self.measurement_names))

    def true_measurement(self) -> np.ndarray:
        return self.model.decode(self.x) + self.bias

    def step(self, command: np.ndarray) -> np.ndarray:
        self.x = self.model.transition(self.x, command)
        return self.true_measurement() + self.noise * self.rng.normal(size=len(self.measurement_names))


def test_decode_jacobian_matches_linear_output_map():
    model = oscillator()
    J = decode_jacobian(model, np.array([0.3, -1.0]))
    np.testing.assert_allclose(J, model.C, atol=1e-8)


def test_reference_shift_matrix_of_linear_encoder():
    model = oscillator()
    E = reference_shift_matrix(model, np.linspace(-1, 1, 20)[:, None])
    np.testing.assert_allclose(E, np.linalg.pinv(model.C), atol=1e-8)


def test_observer_filters_noise_and_estimates_velocity():
    """Open loop under a known input: the EKF state error is well below the raw encoder's."""
    model = oscillator()
    plant = LinearPlant(model, noise=0.1)
    discrete = discretize(model, model.dt_)
    observer = ModelObserver(model, discrete, scale=np.array([1.0, 10.0]), process_noise=0.01)
    encoder = EncoderEstimator(model)
    z = plant.reset(seed=3)
    observer.reset(z[None], np.zeros((1, 1)))
    encoder.reset(z[None], np.zeros((1, 1)))
    inputs = [np.zeros(1)]
    errors_obs, errors_enc = [], []
    for k in range(400):
        u = np.array([math.sin(2 * math.pi * 0.5 * k * model.dt_)])
        z = plant.step(u)
        inputs.append(u)
        x_obs = observer.update(z[None], np.array(inputs), z)
        x_enc = encoder.update(z[None], np.array(inputs), z)
        if k > 100:
            errors_obs.append(abs(x_obs[0] - plant.x[0]))
            errors_enc.append(abs(x_enc[0] - plant.x[0]))
    assert np.mean(errors_obs) < 0.5 * np.mean(errors_enc)
    assert np.mean(errors_obs) < 0.05


def test_observer_skips_dropped_frames():
    model = oscillator()
    observer = ModelObserver(model, discretize(model, model.dt_), scale=np.array([1.0, 10.0]))
    observer.reset(np.zeros((1, 1)), np.zeros((1, 1)))
    x = observer.update(np.zeros((1, 1)), np.ones((2, 1)), np.array([np.nan]))
    np.testing.assert_allclose(x, model.transition(np.zeros(2), np.ones(1)), atol=1e-12)
    assert np.all(np.isfinite(observer._P))


def test_output_disturbance_removes_a_constant_offset():
    """A plant with a 0.5 output bias: the offset-free loop tracks it out, the plain one does not."""
    model = oscillator(axes=3)
    plant = LinearPlant(model, noise=0.0, bias=0.5)
    n = 80
    phase = 2 * np.pi * np.arange(n) / n
    z_ref = 1.0 + 0.5 * np.column_stack([np.sin(phase), np.cos(phase), np.sin(2 * phase)])
    x_ref = np.array([model.encode(z[None]) for z in z_ref])
    settings_ = TrackingSettings(horizon=10, r_weight=1e-4)
    errors = {}
    for disturbance in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            controller = build_controller(
                model, settings_, 0.025, plant.input_lower, plant.input_upper, x_ref, np.zeros(6)
            )
        observer = ModelObserver(
            model,
            controller.problem.discrete,
            scale=np.tile([1.0, 10.0], 3),
            disturbance=disturbance,
            disturbance_noise_mm=0.05,
        )
        result = run_closed_loop(
            plant,
            model,
            controller,
            z_ref,
            x_ref,
            8.0,
            seed=0,
            true_measurement=plant.true_measurement,
            estimator=observer,
        )
        tip = result.log.channels(["true:tip_x", "true:tip_y", "true:tip_z"])
        reference = result.log.channels(["ref:tip_x", "ref:tip_y", "ref:tip_z"])
        errors[disturbance] = float(np.mean(np.linalg.norm(tip[-80:] - reference[-80:], axis=1)))
        if disturbance:
            d = result.log.channels(["disturbance:tip_x", "disturbance:tip_y", "disturbance:tip_z"])[-1]
            np.testing.assert_allclose(d, 0.5, atol=0.02)
    assert errors[False] > 0.5  # the bias on each axis, sqrt(3) * 0.5 in Euclidean norm
    assert errors[True] < 0.05


def test_settings_round_trip_and_validation():
    s = TrackingSettings(estimator="ekf", disturbance=True, u_rest=[0.5, 0.6, 0.5, 0.6])
    assert s.u_rest == (0.5, 0.6, 0.5, 0.6)
    assert TrackingSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="estimator"):
        TrackingSettings(estimator="kalman")
    with pytest.raises(ValueError, match="disturbance"):
        TrackingSettings(disturbance=True)
    with pytest.raises(ValueError, match="measurement_noise_mm"):
        TrackingSettings(measurement_noise_mm=0.0)
    with pytest.raises(ValueError, match="u_rest"):
        TrackingSettings(u_rest="high")


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(["process_noise", "disturbance_noise_mm", "measurement_noise_mm"]),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.text(max_size=3), st.none()
    ),
)
def test_noise_settings_validated(name, value):
    valid = (
        isinstance(value, float)
        and math.isfinite(value)
        and (value > 0 if name == "measurement_noise_mm" else value >= 0)
    )
    if valid:
        assert getattr(TrackingSettings(**{name: value}), name) == value
    else:
        with pytest.raises(ValueError, match=name):
            TrackingSettings(**{name: value})


def test_u_rest_setting_reaches_the_problem():
    """An explicit u_rest wins; by default the MPC pulls towards the model's fitted rest input."""
    model = oscillator()
    model.input_rest_ = np.array([0.7])
    x_ref = np.zeros((5, 2)) + np.array([1.0, 0.0])
    x_ref[0, 0] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = build_controller(model, TrackingSettings(u_rest=1.5), 0.025, [-5.0], [5.0], x_ref, np.zeros(2))
        d = build_controller(model, TrackingSettings(), 0.025, [-5.0], [5.0], x_ref, np.zeros(2))
    np.testing.assert_allclose(c.problem.u_rest, [1.5])
    np.testing.assert_allclose(d.problem.u_rest, [0.7])


def test_prediction_restart_waits_for_a_complete_window():
    """A restart that falls on a dropped frame does not feed NaN to the encoder (models.prediction)."""
    from ssmpc.datasets.trajectory import Trajectory
    from ssmpc.models.prediction import prediction_errors

    model = oscillator(axes=3)
    n = 200
    inputs = np.column_stack([np.sin(np.arange(n) / 7.0 + phase) for phase in (0.0, 1.0, 2.0)])
    x = np.zeros(6)
    z = np.empty((n, 3))
    for k in range(n):
        z[k] = model.decode(x)
        x = model.transition(x, inputs[k])
    z[[0, 10, 20, 21, 57]] = np.nan  # dropped frames, some on restart samples
    trajectory = Trajectory(
        time=np.arange(n) * model.dt_,
        measurements=z,
        inputs=inputs,
        measurement_names=model.measurement_names_,
        input_names=model.input_names_,
    )
    predicted = model.predict(trajectory, horizon=10 * model.dt_)
    finite = np.all(np.isfinite(z), axis=1)
    assert np.all(np.isfinite(predicted.measurements[finite]))
    # the velocity is not encoded (the encoder sees positions only), so errors are small, not zero
    assert prediction_errors([trajectory], [predicted])["mean_error_mm"] < 0.5


def test_process_noise_only_on_coordinates_the_encoder_measures():
    from ssmpc.closed_loop.estimation import _measured_coordinates

    model = oscillator(axes=2)  # the encoder sees positions only; velocities come from the model
    mask = _measured_coordinates(model, np.zeros((1, 2)), np.zeros((1, 2)))
    np.testing.assert_array_equal(mask, [1.0, 0.0, 1.0, 0.0])
    observer = ModelObserver(model, discretize(model, model.dt_), scale=np.ones(4), process_noise=0.5)
    observer.reset(np.zeros((1, 2)), np.zeros((1, 2)))
    np.testing.assert_allclose(np.diag(observer._Q), [0.25, 0.0, 0.25, 0.0])
