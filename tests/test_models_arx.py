"""The linear ARX baseline (the real-data yardstick of the SSM model)."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models.arx import ARXBaseline


def _known_system(n: int, seed: int) -> Trajectory:
    """y[k+1] = 1.6 y[k] - 0.8 y[k-1] + 0.3 u[k] + 0.05 (two channels, one input), no noise."""
    rng = np.random.default_rng(seed)
    u = np.cumsum(rng.normal(0.0, 0.2, (n, 1)), axis=0)
    y = np.zeros((n, 2))
    for k in range(1, n - 1):
        y[k + 1] = 1.6 * y[k] - 0.8 * y[k - 1] + np.array([0.3, -0.2]) * u[k, 0] + 0.05
    return Trajectory(np.arange(n) * 0.025, y, u)


def test_recovers_a_known_arx_system_and_predicts_it_exactly() -> None:
    arx = ARXBaseline().fit([_known_system(400, 0)])
    test = _known_system(300, 1)
    predicted = arx.predict(test)
    np.testing.assert_allclose(predicted.measurements, test.measurements, atol=1e-8)
    np.testing.assert_allclose(arx.coefficients_[0], [1.6, 0.0], atol=1e-9)  # y[k] on channel 0
    np.testing.assert_allclose(arx.coefficients_[-1], [0.05, 0.05], atol=1e-9)  # intercept


def test_creep_features_add_columns_and_keep_the_fit_exact_in_sample() -> None:
    data = _known_system(400, 0)
    plain, creep = ARXBaseline().fit([data]), ARXBaseline(creep_time_constants=(0.5,), ridge=0.0).fit([data])
    # rows: 2 channels x 2 samples, inputs (u; with creep also |u| and one filter each of u and |u|), 1
    assert plain.coefficients_.shape == (2 * 2 + 1 + 1, 2)
    assert creep.coefficients_.shape == (2 * 2 + 4 + 1, 2)
    np.testing.assert_allclose(creep.predict(data).measurements, data.measurements, atol=1e-6)


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="`delays`"):
        ARXBaseline(delays=-1)
    with pytest.raises(ValueError, match="`creep_time_constants`"):
        ARXBaseline(creep_time_constants=(0.0,))
    with pytest.raises(ValueError, match="`creep_time_constants`"):
        ARXBaseline(creep_time_constants="0.5")
    for ridge in (-1.0, "1e-6", float("nan")):
        with pytest.raises(ValueError, match="`ridge`"):
            ARXBaseline(ridge=ridge)
    decay = Trajectory(np.arange(10) * 0.025, np.zeros((10, 2)))
    with pytest.raises(ValueError, match="with inputs"):
        ARXBaseline().fit([decay])
    with pytest.raises(RuntimeError, match="not fitted"):
        ARXBaseline().predict(_known_system(20, 0))
    fitted = ARXBaseline().fit([_known_system(50, 0)])
    with pytest.raises(ValueError, match="no inputs"):
        fitted.predict(decay)
    short = _known_system(50, 0).slice(0, 2)
    with pytest.raises(ValueError, match="at least 3 samples"):
        fitted.predict(short)
    other = _known_system(50, 0)
    with pytest.raises(ValueError, match="2 channels and 1 inputs; received 1 and 1"):
        fitted.predict(other.replace(measurements=other.measurements[:, :1], measurement_names=("y0",)))
    with pytest.raises(ValueError, match="of the model.s 0.025 s"):
        fitted.predict(other.replace(time=other.time * 2))
    gap = other.measurements.copy()
    gap[0] = np.nan
    with pytest.raises(ValueError, match="initial condition"):
        fitted.predict(other.replace(measurements=gap))
    with pytest.raises(ValueError, match="complete rows"):
        ARXBaseline().fit([other.replace(measurements=np.full_like(other.measurements, np.nan))])
    with pytest.raises(ValueError, match=r"`forced\[1\]` must be uniformly sampled"):
        ARXBaseline().fit([other, other.replace(time=other.time * 2)])
