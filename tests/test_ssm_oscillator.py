"""SSM on a damped nonlinear two-DOF oscillator whose slow SSM is known.

Modal form: a hardening Duffing slow mode q1 (omega 2 rad/s, damping ratio 0.02) drives a fast,
strongly damped mode q2 through q1^2, so the slow SSM is curved and its reduced dynamics are
the Duffing oscillator: linear eigenvalues -zeta w +- i w sqrt(1 - zeta^2) and the backbone
w(a) ~= w + 3 kappa a^2 / (8 w). Two measured channels mix q1 and q2.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ssmpc.datasets import Trajectory
from ssmpc.models.ssm import SSMModel

W1, Z1, W2, Z2, KAPPA, GAMMA = 2.0, 0.02, 7.0, 0.2, 0.5, 1.0
MIX = np.array([[1.0, 0.3], [0.5, -1.0]])
DT = 0.05
TRUE_SLOW = complex(-Z1 * W1, W1 * np.sqrt(1 - Z1**2))


def _rhs(t: float, s: np.ndarray) -> list[float]:
    q1, v1, q2, v2 = s
    return [
        v1,
        -2 * Z1 * W1 * v1 - W1**2 * q1 - KAPPA * q1**3,
        v2,
        -2 * Z2 * W2 * v2 - W2**2 * q2 - GAMMA * q1**2,
    ]


def _decay(amplitude: float, phase: float, duration: float = 100.0, trim: float = 3.0) -> Trajectory:
    """A free decay; the first ``trim`` s (fast transient off the SSM) are dropped."""
    s0 = [amplitude * np.cos(phase), -amplitude * W1 * np.sin(phase), 0.0, 0.0]
    t = np.arange(0.0, duration + trim, DT)
    sol = solve_ivp(_rhs, (0, t[-1]), s0, t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853")
    y = np.column_stack([sol.y[0], sol.y[2]]) @ MIX.T
    keep = t >= trim - 1e-9
    return Trajectory(
        t[keep] - t[keep][0], y[keep], measurement_names=("y1", "y2"), metadata={"kind": "decay"}
    )


@pytest.fixture(scope="module")
def decays() -> list[Trajectory]:
    return [_decay(a, p) for a, p in [(1.2, 0.0), (1.0, 1.0), (0.8, 2.0), (1.1, 3.0), (0.6, 4.0), (1.3, 5.0)]]


@pytest.fixture(scope="module")
def model(decays: list[Trajectory]) -> SSMModel:
    return SSMModel(n_state=2, delays=3, order=3, alpha="cv", alpha_grid=(1e-8, 1e-4)).fit(decays)


def _frequency(signal: np.ndarray, dt: float, cycles: int) -> float:
    """Mean angular frequency over the first ``cycles`` cycles (upward zero crossings, interpolated)."""
    s = signal - 0.0
    up = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
    times = (up + (-s[up] / (s[up + 1] - s[up]))) * dt
    if times.size < cycles + 1:
        raise AssertionError(f"only {times.size} zero crossings; need {cycles + 1}")
    return float(2 * np.pi * cycles / (times[cycles] - times[0]))


def test_linear_eigenvalues_match_the_slow_mode_within_one_percent(model: SSMModel) -> None:
    eigenvalues = model.linear_eigenvalues()
    assert eigenvalues.shape == (2,)
    slow = eigenvalues[np.argmax(eigenvalues.imag)]
    assert abs(slow - TRUE_SLOW) / abs(TRUE_SLOW) < 0.01
    assert abs(slow.imag - TRUE_SLOW.imag) / TRUE_SLOW.imag < 0.01
    assert abs(slow.real - TRUE_SLOW.real) / abs(TRUE_SLOW.real) < 0.05
    assert np.all(eigenvalues.real < 0)


def test_backbone_amplitude_dependent_frequency_is_recovered(model: SSMModel) -> None:
    held_out = _decay(1.25, 0.5, duration=30.0)
    predicted = model.predict(held_out)
    y, yhat = held_out.measurements[:, 0], predicted.measurements[:, 0]
    true_large = _frequency(y, DT, 3)  # amplitude ~1.2
    model_large = _frequency(yhat, DT, 3)
    # the hardening shifts the frequency well away from the linear one ...
    assert true_large / W1 - 1 > 0.025
    # ... and the SSM model reproduces the shift
    assert abs(model_large - true_large) / true_large < 0.005
    # at small amplitude both return to the linear frequency
    small = _decay(0.1, 0.0, duration=30.0)
    assert abs(_frequency(model.predict(small).measurements[:, 0], DT, 5) - W1) / W1 < 0.005
    # and the decay itself is predicted: NMTE in percent over the 30 s
    error = np.mean(np.linalg.norm(held_out.measurements - predicted.measurements, axis=1))
    assert 100 * error / np.max(np.linalg.norm(held_out.measurements, axis=1)) < 3.0


def test_linear_model_has_no_backbone(decays: list[Trajectory]) -> None:
    """The nonlinear terms matter: an order-1 model's frequency does not depend on the amplitude."""
    linear = SSMModel(n_state=2, delays=3, order=1, alpha=1e-8).fit(decays)
    large, small = _decay(1.25, 0.5, duration=30.0), _decay(0.1, 0.0, duration=30.0)
    ratio_true = _frequency(large.measurements[:, 0], DT, 3) / _frequency(small.measurements[:, 0], DT, 5)
    ratio_linear = _frequency(linear.predict(large).measurements[:, 0], DT, 3) / _frequency(
        linear.predict(small).measurements[:, 0], DT, 5
    )
    assert ratio_true > 1.025
    assert abs(ratio_linear - 1.0) < 0.002


def test_cross_validation_chooses_the_cubic_order(decays: list[Trajectory]) -> None:
    model = SSMModel(n_state=2, delays=3, order="cv", alpha=1e-8, order_grid=(1, 3)).fit(decays[:4])
    assert model.order_ == 3
    scores = np.array(model.cv_["scores"])
    assert scores.shape == (2, 1) and scores[1, 0] < 0.5 * scores[0, 0]


def test_n_state_from_singular_values_and_cv(decays: list[Trajectory]) -> None:
    by_svd = SSMModel(n_state="svd", energy=0.99, delays=3, order=3, alpha=1e-8).fit(decays[:3])
    assert by_svd.n_state_ == 2
    by_cv = SSMModel(n_state="cv", n_state_grid=(1, 2), delays=3, order=3, alpha=1e-8).fit(decays[:3])
    assert by_cv.n_state_ == 2
    assert by_cv.cv_["n_state_scores"][1] < by_cv.cv_["n_state_scores"][0]
