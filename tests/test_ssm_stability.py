"""Every eigenvalue of the fitted linear part R1 has a negative real part, even when the data pull
the unconstrained fit unstable."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ssmpc.datasets import Trajectory
from ssmpc.models.ssm import SSMModel, stabilize_linear_part


def _growing(amplitude: float, phase: float, growth: float = 0.05, omega: float = 3.0) -> Trajectory:
    """An oscillation whose amplitude grows (negative damping) plus a small cubic distortion."""
    t = np.arange(0.0, 20.0, 0.02)
    envelope = amplitude * np.exp(growth * t)
    q = envelope * np.cos(omega * t + phase)
    y = np.column_stack([q + 0.05 * q**3, 0.5 * q - 0.02 * q**2])
    return Trajectory(t, y, measurement_names=("a", "b"), metadata={"kind": "decay"})


@pytest.fixture(scope="module")
def unstable_data() -> list[Trajectory]:
    return [_growing(a, p) for a, p in [(0.3, 0.0), (0.25, 1.0), (0.35, 2.0)]]


@pytest.mark.parametrize("order", [1, 3])
def test_unstable_data_still_give_a_stable_linear_part(unstable_data: list[Trajectory], order: int) -> None:
    model = SSMModel(n_state=2, delays=2, order=order, alpha=1e-8, min_damping=0.02, equilibrium="zero").fit(
        unstable_data
    )
    info = model.fit_info_
    # the unconstrained fit really is unstable (growth rate ~ +0.05 1/s) ...
    assert info["unconstrained_max_real_eigenvalue"] > 0.03
    assert info["stabilized"] is True
    # ... and the model's R1 is not: every eigenvalue has damping ratio >= min_damping
    eigenvalues = np.linalg.eigvals(model.linear_part_)
    assert np.all(eigenvalues.real < 0)
    assert np.all(-eigenvalues.real / np.abs(eigenvalues) >= 0.02 - 1e-9)
    # the oscillation frequency is kept
    assert abs(np.max(eigenvalues.imag) - 3.0) / 3.0 < 0.02
    assert model.summary()["stabilized"] is True
    assert np.all(np.isfinite(model.dynamics_coefficients_))


def test_stable_data_are_not_touched() -> None:
    t = np.arange(0.0, 40.0, 0.02)
    q = np.exp(-0.2 * t) * np.cos(3.0 * t)
    data = [Trajectory(t, np.column_stack([q, 0.5 * q]), metadata={"kind": "decay"})]
    model = SSMModel(n_state=2, delays=2, order=1, alpha=1e-10).fit(data)
    assert model.fit_info_["stabilized"] is False
    eigenvalues = np.linalg.eigvals(model.linear_part_)
    np.testing.assert_allclose(np.sort(eigenvalues.real), [-0.2, -0.2], atol=2e-3)


@settings(max_examples=60, deadline=None)
@given(
    matrix=arrays(np.float64, (4, 4), elements=st.floats(-5, 5, allow_nan=False)),
    zeta=st.floats(0.0, 0.5),
)
def test_projection_always_yields_the_required_damping(matrix: np.ndarray, zeta: float) -> None:
    projected, changed = stabilize_linear_part(matrix, zeta)
    eigenvalues = np.linalg.eigvals(projected)
    assert np.all(np.isfinite(projected))
    assert np.all(eigenvalues.real < 0)
    required = max(zeta, 1e-6)
    assert np.all(-eigenvalues.real >= required * np.abs(eigenvalues) * (1 - 1e-6) - 1e-9)
    if not changed:
        np.testing.assert_array_equal(projected, matrix)


def test_min_damping_is_validated(unstable_data: list[Trajectory]) -> None:
    with pytest.raises(ValueError, match="`min_damping` must be a number in \\[0, 1\\); received 1.5"):
        SSMModel(min_damping=1.5).fit(unstable_data)
