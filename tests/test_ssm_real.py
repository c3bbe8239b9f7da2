"""The SSM model on the real robot's measurements (the bundled ssmpc/data/sorolaser_real).

Fit on 8 of the 10 decays and one forced run; predict the other forced run open loop over its
whole 120 s and the two held-out decays. Figures measured on the development machine (default
hyper-parameters: n from the singular values = 4, input lag chosen 0.1 s, input features chosen
``"abs"`` (the commands are signed), creep time constants chosen (0.5, 3) s: 14 states):

* run1 held out: mean error 1.035 mm, NMTE 7.3 % (restarting every 1 s: 1.048 mm);
  run0 held out (slow test): 0.790 mm, NMTE 7.1 %;
* decays 08, 09 held out: mean error 0.76 mm, NMTE 10.3 % (the creep states stay at rest);
* a plain linear ARX model with one delay (y[k+1] from y[k], y[k-1], u[k]) on the same split:
  1.139 mm (run1) and 0.949 mm (run0): the default SSM model is 9 % and 17 % below it;
* the same ARX model with the creep features as extra inputs (first-order low-pass filters of u
  and |u| with the same time constants): 0.957 mm (run1) and 0.807 mm (run0): better than the
  SSM model on run1, level on run0 (slow test). So on these data the SSM's gain over ARX comes
  from the input features, not from the SSM structure;
* slower creep filters (20 and 100 s) predicted the held-out runs better (0.80 / 0.58 mm) but are
  not identifiable from 120 s zero-mean runs: a 300-unit step then moved the tip by hundreds of
  mm after 2 minutes and an MPC on that model diverged; the default grid stops at 3 s and a test
  below checks the step response;
* **a per-run offset**: every model's prediction of the held-out run is off by a constant of
  0.4-0.8 mm (mostly z for the SSM, y and z for ARX), with opposite signs when the runs swap roles
  (the rest pose drifts during each run: both end 1.5-2 mm from where they started, with the
  commands back at zero; 0.3-0.6 mm remain when half of the held-out run is trained on). With each
  model's constant removed the SSM's error is 0.73 / 0.57 mm against 1.02 / 0.78 mm for the plain
  ARX model (29 % / 27 % lower) and 0.72 / 0.57 mm for the ARX model with the same features
  (``benchmarks/bench_real_holdout.py``);
* without creep states: default 1.195 mm / 1.144 mm, ``input_features="abs"`` 1.106 mm / 0.883 mm;
  the paper's plain structure (no lag, derivative fit of C_r): 2.03 mm (run1).

The tolerances below are regression bounds ~10-15 % above the measured figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models import prediction_errors
from ssmpc.models.arx import ARXBaseline
from ssmpc.models.ssm import SSMModel


def _fit(real_data: tuple[list[Trajectory], list[Trajectory]], train_run: int) -> SSMModel:
    decays, forced = real_data
    return SSMModel().fit(decays[:8], [forced[train_run]])


def _arx_mean_error(train: Trajectory, test: Trajectory, creep: tuple[float, ...] = ()) -> float:
    """Open-loop mean tip error of the linear ARX baseline with one delay; with ``creep`` time
    constants its inputs also hold |u| and low-pass filters of u and |u| (the SSM's features)."""
    arx = ARXBaseline(creep_time_constants=creep, ridge=1e-6 if creep else 0.0).fit([train])
    return prediction_errors([test], [arx.predict(test)], skip=2)["mean_error_mm"]


@pytest.fixture(scope="module")
def model(real_data: tuple[list[Trajectory], list[Trajectory]]) -> SSMModel:
    return _fit(real_data, 0)


def test_model_structure_on_real_data(model: SSMModel) -> None:
    assert model.n_chart_ == 4  # two bending directions, position and velocity
    assert model.input_lag_ == pytest.approx(0.1)
    # signed commands: [v, |v|] features; slow creep/relaxation: the bank of two filters
    assert model.input_features_ == "abs"
    np.testing.assert_array_equal(model.creep_time_constants_, [0.5, 3.0])
    assert model.n_state_ == 4 + 2 + 8
    none, bank = model.cv_["creep_costs"]
    assert bank < none / 1.6  # chosen by the single-run rule; measured 0.151 vs 0.248 (1.64 x)
    eigenvalues = model.linear_eigenvalues()
    frequencies = np.abs(eigenvalues.imag) / (2 * np.pi)
    damping = -eigenvalues.real / np.abs(eigenvalues)
    # the README: first mode about 3.3 Hz, damping ratio about 0.09
    np.testing.assert_allclose(frequencies, 3.2, atol=0.15)
    np.testing.assert_allclose(damping, 0.1, atol=0.03)


def test_held_out_forced_run_open_loop(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    run1 = real_data[1][1]
    whole = prediction_errors([run1], [model.predict(run1)], skip=model.n_history_)
    assert whole["n_samples"] > 4700
    assert whole["mean_error_mm"] < 1.15  # measured 1.035 mm
    assert whole["nmte_percent"] < 8.2  # measured 7.28 %
    restarted = prediction_errors([run1], [model.predict(run1, horizon=1.0)], skip=model.n_history_)
    assert restarted["mean_error_mm"] < 1.15  # measured 1.048 mm


def test_the_creep_states_keep_a_plausible_static_gain(model: SSMModel) -> None:
    """A held input step: the tip settles near its fast response (creep adds a relaxation, not a
    drift); the 20/100 s filters failed this by two orders of magnitude."""
    dt = model.dt_
    for j in range(2):
        u = np.zeros((int(120.0 / dt), 2))
        u[:, j] = 300.0
        y = model.decode(model.simulate(np.zeros(model.n_state_), u, dt))[:, 1:]
        fast, late = np.linalg.norm(y[int(3.0 / dt)]), np.linalg.norm(y[-1])
        assert 1.0 < fast < 5.0 and 0.5 * fast < late < 2.0 * fast  # measured 2.3 -> 2.0 mm


def test_default_model_beats_the_arx_baseline(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    forced = real_data[1]
    error = prediction_errors([forced[1]], [model.predict(forced[1])], skip=model.n_history_)["mean_error_mm"]
    arx = _arx_mean_error(forced[0], forced[1])
    assert arx == pytest.approx(1.139, abs=0.01)
    assert error < 0.95 * arx  # measured 1.035 mm = 0.91 x ARX


def test_the_held_out_run_offset_and_the_dynamic_part(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """Run1 held out sits off what run0 predicts by a constant (z: SSM -0.73 mm, ARX -0.37 mm; the
    signs flip when the runs swap roles, ``benchmarks/bench_real_holdout.py``). With each model's
    constant removed, the SSM's error is 0.71 x the plain ARX model's (0.729 vs 1.023 mm)."""
    run0, run1 = real_data[1]
    arx = ARXBaseline().fit([run0])
    errors = {}
    for name, predicted in (("ssm", model.predict(run1)), ("arx", arx.predict(run1))):
        e = (run1.measurements - predicted.measurements)[2:]
        errors[name] = (e.mean(axis=0), np.mean(np.linalg.norm(e - e.mean(axis=0), axis=1)))
    assert errors["ssm"][0][2] < -0.5 and errors["arx"][0][2] < -0.25  # measured -0.73, -0.37 mm
    assert errors["ssm"][1] < 0.8 * errors["arx"][1]  # measured 0.729 vs 1.023 mm


def test_held_out_decays(model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    held = real_data[0][8:]
    errors = prediction_errors(held, [model.predict(d) for d in held], skip=model.n_history_)
    assert errors["mean_error_mm"] < 0.85  # measured 0.763 mm
    assert errors["nmte_percent"] < 11.5  # measured 10.26 %


def test_input_lag_and_simulation_fit_matter(real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    """The paper's plain structure (no lag, C_r from the derivative residual) predicts worse.

    (With ``control_fit="derivative"`` the automatic creep and input-feature choices mean none and
    linear, so this is still exactly the paper's model.)"""
    decays, forced = real_data
    plain = SSMModel(input_lag=0.0, control_fit="derivative").fit(decays[:8], forced[:1])
    assert plain.n_state_ == 4 and plain.n_creep_ == 0 and plain.input_features_ == "linear"
    run1 = forced[1]
    error = prediction_errors([run1], [plain.predict(run1)], skip=plain.n_history_)["mean_error_mm"]
    assert error > 1.8  # measured 2.03 mm


def test_abs_input_features_beat_the_arx_baseline(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    """|v| features alone (no creep states) already beat the ARX baseline, narrowly."""
    decays, forced = real_data
    model = SSMModel(input_features="abs", creep_time_constants=()).fit(decays[:8], forced[:1])
    run1 = forced[1]
    error = prediction_errors([run1], [model.predict(run1)], skip=model.n_history_)["mean_error_mm"]
    assert error < 1.13  # measured 1.106 mm
    assert error < _arx_mean_error(forced[0], forced[1])


@pytest.mark.slow
def test_other_split_and_arx_baseline(real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    decays, forced = real_data
    model = _fit(real_data, 1)
    run0 = forced[0]
    errors = prediction_errors([run0], [model.predict(run0)], skip=model.n_history_)
    assert errors["mean_error_mm"] < 0.88 and errors["nmte_percent"] < 7.9  # measured 0.790 mm, 7.07 %
    arx = _arx_mean_error(forced[1], forced[0])
    assert arx == pytest.approx(0.949, abs=0.01)
    assert errors["mean_error_mm"] < 0.9 * arx  # measured 0.83 x ARX
    abs_model = SSMModel(input_features="abs", creep_time_constants=()).fit(decays[:8], forced[1:])
    error = prediction_errors([run0], [abs_model.predict(run0)], skip=abs_model.n_history_)["mean_error_mm"]
    assert error < 0.97  # measured 0.883 mm
    assert _arx_mean_error(forced[0], forced[1]) == pytest.approx(1.139, abs=0.01)


@pytest.mark.slow
def test_an_arx_model_with_the_same_creep_features_is_as_good(
    model: SSMModel, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """The honest comparison: ARX with the creep filters of u and |u| as extra inputs does as well
    as the SSM model on these slow (< 1.1 Hz) forced runs: better on run1, level on run0."""
    forced = real_data[1]
    taus = tuple(float(t) for t in model.creep_time_constants_)
    arx_run1 = _arx_mean_error(forced[0], forced[1], creep=taus)
    arx_run0 = _arx_mean_error(forced[1], forced[0], creep=taus)
    assert arx_run1 == pytest.approx(0.957, abs=0.02) and arx_run0 == pytest.approx(0.807, abs=0.02)
    error = prediction_errors([forced[1]], [model.predict(forced[1])], skip=model.n_history_)["mean_error_mm"]
    assert error > arx_run1  # measured 1.035 against 0.957 mm
    other = _fit(real_data, 1)
    error = prediction_errors([forced[0]], [other.predict(forced[0])], skip=other.n_history_)["mean_error_mm"]
    assert abs(error - arx_run0) < 0.05  # measured 0.790 against 0.807 mm
