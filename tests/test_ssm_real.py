"""The SSM model on the real robot's measurements (shared/data/sorolaser_real).

Fit on 8 of the 10 decays and one forced run; predict the other forced run open loop over its
whole 120 s and the two held-out decays. Figures measured on the development machine (default
hyper-parameters; n from the singular values = 4, input lag chosen 0.1 s):

* run1 held out: mean error 1.195 mm, NMTE 8.4 % (restarting every 1 s: 1.21 mm);
  run0 held out (slow test): 1.144 mm, NMTE 10.2 %;
* decays 08, 09 held out: mean error 0.74 mm, NMTE 9.7 %;
* a plain linear ARX model with one delay (y[k+1] from y[k], y[k-1], u[k]) on the same split:
  1.14 mm (run1) and 0.95 mm (run0): the default SSM model does NOT do clearly better on these data;
* with ``input_features="abs"`` (C_r acting on [v, |v|] of the lagged input v): 1.106 mm (run1)
  and 0.883 mm (run0), 3 % and 7 % below the ARX model.

The tolerances below are regression bounds ~15 % above the measured figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmpc.datasets import Trajectory, read_real_npz
from ssmpc.models import prediction_errors
from ssmpc.models.ssm import SSMModel

REAL = Path("/work/shared/data/sorolaser_real")


@pytest.fixture(scope="module")
def data() -> tuple[list[Trajectory], list[Trajectory]]:
    return read_real_npz(REAL / "decays.npz"), read_real_npz(REAL / "forced.npz")


def _fit(data: tuple[list[Trajectory], list[Trajectory]], train_run: int) -> SSMModel:
    decays, forced = data
    return SSMModel().fit(decays[:8], [forced[train_run]])


def _arx_mean_error(train: Trajectory, test: Trajectory) -> float:
    """Open-loop mean tip error of a linear ARX model with one delay."""

    def rows(t: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        y, u = t.measurements, t.inputs / 1000.0
        return np.hstack([y[1:-1], y[:-2], u[1:-1], np.ones((len(y) - 2, 1))]), y[2:]

    features, targets = rows(train)
    weights = np.linalg.lstsq(features, targets, rcond=None)[0]
    y, u = test.measurements, test.inputs / 1000.0
    predicted = np.array(y)
    for k in range(1, len(y) - 1):
        predicted[k + 1] = np.hstack([predicted[k], predicted[k - 1], u[k], 1.0]) @ weights
    return float(np.mean(np.linalg.norm(y - predicted, axis=1)))


@pytest.fixture(scope="module")
def model(data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    return _fit(data, 0)


def test_model_structure_on_real_data(model: SSMModel) -> None:
    assert model.n_chart_ == 4  # two bending directions, position and velocity
    assert model.input_lag_ == pytest.approx(0.1)
    eigenvalues = model.linear_eigenvalues()
    frequencies = np.abs(eigenvalues.imag) / (2 * np.pi)
    damping = -eigenvalues.real / np.abs(eigenvalues)
    # the README: first mode about 3.3 Hz, damping ratio about 0.09
    np.testing.assert_allclose(frequencies, 3.2, atol=0.15)
    np.testing.assert_allclose(damping, 0.1, atol=0.03)


def test_held_out_forced_run_open_loop(
    model: SSMModel, data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    run1 = data[1][1]
    whole = prediction_errors([run1], [model.predict(run1)], skip=model.n_history_)
    assert whole["n_samples"] > 4700
    assert whole["mean_error_mm"] < 1.4
    assert whole["nmte_percent"] < 10.0
    restarted = prediction_errors([run1], [model.predict(run1, horizon=1.0)], skip=model.n_history_)
    assert restarted["mean_error_mm"] < 1.4


def test_held_out_decays(model: SSMModel, data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    held = data[0][8:]
    errors = prediction_errors(held, [model.predict(d) for d in held], skip=model.n_history_)
    assert errors["mean_error_mm"] < 0.85
    assert errors["nmte_percent"] < 11.5


def test_input_lag_and_simulation_fit_matter(data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    """The paper's plain structure (no lag, C_r from the derivative residual) predicts worse."""
    decays, forced = data
    plain = SSMModel(input_lag=0.0, control_fit="derivative").fit(decays[:8], forced[:1])
    run1 = forced[1]
    error = prediction_errors([run1], [plain.predict(run1)], skip=plain.n_history_)["mean_error_mm"]
    assert error > 1.8  # measured 2.03 mm


def test_abs_input_features_beat_the_arx_baseline(data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    decays, forced = data
    model = SSMModel(input_features="abs").fit(decays[:8], forced[:1])
    run1 = forced[1]
    error = prediction_errors([run1], [model.predict(run1)], skip=model.n_history_)["mean_error_mm"]
    assert error < 1.13  # measured 1.106 mm
    assert error < _arx_mean_error(forced[0], forced[1])


@pytest.mark.slow
def test_other_split_and_arx_baseline(data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    decays, forced = data
    model = _fit(data, 1)
    run0 = forced[0]
    errors = prediction_errors([run0], [model.predict(run0)], skip=model.n_history_)
    assert errors["mean_error_mm"] < 1.35 and errors["nmte_percent"] < 12.0
    assert _arx_mean_error(forced[1], forced[0]) == pytest.approx(0.949, abs=0.01)
    abs_model = SSMModel(input_features="abs").fit(decays[:8], forced[1:])
    error = prediction_errors([run0], [abs_model.predict(run0)], skip=abs_model.n_history_)["mean_error_mm"]
    assert error < 0.92  # measured 0.883 mm
    assert _arx_mean_error(forced[0], forced[1]) == pytest.approx(1.139, abs=0.01)
