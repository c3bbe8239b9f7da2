"""The default SSM model on the real robot's measurements (the bundled ssmpc/data/sorolaser_real).

The default SSM is the one ``ssmpc fit ssm`` fits (:func:`ssmpc.models.delay.fit_model`): C_r
refined on the forced runs' simulation error, behind the full shared input path, whose dead time and
lag, |u| features and creep set are chosen on the training run's two halves. Fit on 8 of the 10
decays and one forced run; predict the other forced run open loop over its whole 120 s and the two
held-out decays. Figures measured on the development machine (n from the singular values = 4, dead
time 0, lag chosen 0.1 s, features ``"abs"`` (the commands are signed), creep set (0.5, 3) s chosen:
14 states; the same figures, to 0.001 mm, as the SSM's former own lag, features and creep states):

* run1 held out: mean error 1.034 mm, NMTE 7.3 % (restarting every 1 s: 1.048 mm);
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
  commands back at zero). With each model's constant removed the SSM's error is 0.73 mm against
  1.02 mm for the plain ARX model (29 % lower; ``benchmarks/bench_real_holdout.py``);
* without creep filters (the path's |u| features alone): 1.106 mm / 0.882 mm; the SSM on its own
  input path (no lag, features or creep; C_r by the simulation fit): 1.88 mm; the paper's plain
  structure (C_r by the derivative fit as well): 2.03 mm (run1).

The tolerances below are regression bounds ~10-15 % above the measured figures.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models import prediction_errors
from ssmpc.models.arx import ARXBaseline
from ssmpc.models.delay import fit_model
from ssmpc.models.ssm import SSMModel


def _fit(real_data: tuple[list[Trajectory], list[Trajectory]], train_run: int, **options: Any) -> Any:
    decays, forced = real_data
    return fit_model("ssm", decays[:8], [forced[train_run]], **options)[0]


def _arx_mean_error(train: Trajectory, test: Trajectory, creep: tuple[float, ...] = ()) -> float:
    """Open-loop mean tip error of the linear ARX baseline with one delay; with ``creep`` time
    constants its inputs also hold |u| and low-pass filters of u and |u| (the path's features)."""
    arx = ARXBaseline(creep_time_constants=creep, ridge=1e-6 if creep else 0.0).fit([train])
    return prediction_errors([test], [arx.predict(test)], skip=2)["mean_error_mm"]


def _error(model: Any, run: Trajectory) -> float:
    return prediction_errors([run], [model.predict(run)], skip=model.n_history_)["mean_error_mm"]


@pytest.fixture(scope="module")
def fitted(real_data: tuple[list[Trajectory], list[Trajectory]]) -> tuple[Any, dict[str, Any]]:
    """The default SSM fitted on run0 and the input path's report."""
    decays, forced = real_data
    return fit_model("ssm", decays[:8], forced[:1])


@pytest.fixture(scope="module")
def model(fitted: tuple[Any, dict[str, Any]]) -> Any:
    return fitted[0]


def test_model_structure_on_real_data(model: Any) -> None:
    assert model.kind == "input_path" and model.inner_.kind == "ssm"
    assert model.inner_.n_chart_ == 4  # two bending directions, position and velocity
    assert model.input_delay_ == 0 and model.input_lag == pytest.approx(0.1)
    # signed commands: [v, |v|] features; slow creep/relaxation: the bank of two filters
    assert model.input_features_ == "abs" and model.path_.taus == (0.5, 3.0)
    assert model.n_state_ == 4 + 2 + 8 and model.n_memory_ == 2 + 8
    eigenvalues = model.inner_.linear_eigenvalues()
    frequencies = np.abs(eigenvalues.imag) / (2 * np.pi)
    damping = -eigenvalues.real / np.abs(eigenvalues)
    # the README: first mode about 3.3 Hz, damping ratio about 0.09
    np.testing.assert_allclose(frequencies, 3.2, atol=0.15)
    np.testing.assert_allclose(damping, 0.1, atol=0.03)


def test_the_creep_set_is_chosen_on_the_training_runs_halves(fitted: tuple[Any, dict[str, Any]]) -> None:
    report = fitted[1]
    scores = report["creep_scores_mm"]
    assert report["input_path"] == "shared" and report["input_delay"] == 0 and report["input_lag"] == 0.1
    assert report["creep_time_constants"] == [0.5, 3.0]
    assert scores["(0.5, 3)"] < 0.95 * scores["()"]  # beyond the 5 % rule; measured 0.686 vs 0.779 mm


def test_held_out_forced_run_open_loop(
    model: Any, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    run1 = real_data[1][1]
    whole = prediction_errors([run1], [model.predict(run1)], skip=model.n_history_)
    assert whole["n_samples"] > 4700
    assert whole["mean_error_mm"] < 1.15  # measured 1.034 mm
    assert whole["nmte_percent"] < 8.2  # measured 7.28 %
    restarted = prediction_errors([run1], [model.predict(run1, horizon=1.0)], skip=model.n_history_)
    assert restarted["mean_error_mm"] < 1.15  # measured 1.048 mm


def test_the_creep_states_keep_a_plausible_static_gain(model: Any) -> None:
    """A held input step: the tip settles near its fast response (creep adds a relaxation, not a
    drift); the 20/100 s filters failed this by two orders of magnitude."""
    dt = model.dt_
    for j in range(2):
        u = np.zeros((int(120.0 / dt), 2))
        u[:, j] = 300.0
        y = model.decode(model.simulate(np.zeros(model.n_state_), u, dt))[:, 1:]
        fast, late = np.linalg.norm(y[int(3.0 / dt)]), np.linalg.norm(y[-1])
        assert 1.0 < fast < 5.0 and 0.5 * fast < late < 2.0 * fast  # measured 2.2 -> 1.9, 2.7 -> 2.3 mm


def test_default_model_beats_the_arx_baseline(
    model: Any, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    forced = real_data[1]
    arx = _arx_mean_error(forced[0], forced[1])
    assert arx == pytest.approx(1.139, abs=0.01)
    assert _error(model, forced[1]) < 0.95 * arx  # measured 1.034 mm = 0.91 x ARX


def test_the_held_out_run_offset_and_the_dynamic_part(
    model: Any, real_data: tuple[list[Trajectory], list[Trajectory]]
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


def test_held_out_decays(model: Any, real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    held = real_data[0][8:]
    errors = prediction_errors(held, [model.predict(d) for d in held], skip=model.n_history_)
    assert errors["mean_error_mm"] < 0.85  # measured 0.763 mm
    assert errors["nmte_percent"] < 11.5  # measured 10.26 %


def test_the_input_path_and_the_simulation_fit_matter(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    """Without the shared path (the SSM's own input path: the dead time only) the SSM predicts much
    worse, and the paper's plain structure (C_r from the derivative residual too) worse still."""
    decays, forced = real_data
    run1 = forced[1]
    own = SSMModel().fit(decays[:8], forced[:1])
    plain = SSMModel(control_fit="derivative").fit(decays[:8], forced[:1])
    assert own.n_state_ == plain.n_state_ == 4 and own.n_memory_ == 0
    assert 1.7 < _error(own, run1) < _error(plain, run1)  # measured 1.88 and 2.03 mm


def test_abs_input_features_beat_the_arx_baseline(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    """The path's |v| features alone (no creep filters) already beat the ARX baseline, narrowly."""
    model = _fit(real_data, 0, input_delay=0, path_options={"creep_time_constants": ()})  # d = 0 here
    assert model.n_creep_ == 0 and model.input_features_ == "abs"
    forced = real_data[1]
    error = _error(model, forced[1])
    assert error < 1.13  # measured 1.106 mm
    assert error < _arx_mean_error(forced[0], forced[1])


@pytest.mark.slow
def test_other_split_and_arx_baseline(real_data: tuple[list[Trajectory], list[Trajectory]]) -> None:
    forced = real_data[1]
    model = _fit(real_data, 1)
    run0 = forced[0]
    errors = prediction_errors([run0], [model.predict(run0)], skip=model.n_history_)
    assert errors["mean_error_mm"] < 0.88 and errors["nmte_percent"] < 7.9  # measured 0.790 mm, 7.07 %
    arx = _arx_mean_error(forced[1], forced[0])
    assert arx == pytest.approx(0.949, abs=0.01)
    assert errors["mean_error_mm"] < 0.9 * arx  # measured 0.83 x ARX
    abs_model = _fit(real_data, 1, path_options={"creep_time_constants": ()})
    assert _error(abs_model, run0) < 0.97  # measured 0.882 mm
    assert _arx_mean_error(forced[0], forced[1]) == pytest.approx(1.139, abs=0.01)


@pytest.mark.slow
def test_an_arx_model_with_the_same_creep_features_is_as_good(
    model: Any, real_data: tuple[list[Trajectory], list[Trajectory]]
) -> None:
    """The honest comparison: ARX with the creep filters of u and |u| as extra inputs does as well
    as the SSM model on these slow (< 1.1 Hz) forced runs: better on run1, level on run0."""
    forced = real_data[1]
    taus = model.path_.taus
    arx_run1 = _arx_mean_error(forced[0], forced[1], creep=taus)
    arx_run0 = _arx_mean_error(forced[1], forced[0], creep=taus)
    assert arx_run1 == pytest.approx(0.957, abs=0.02) and arx_run0 == pytest.approx(0.807, abs=0.02)
    assert _error(model, forced[1]) > arx_run1  # measured 1.034 against 0.957 mm
    other = _fit(real_data, 1)
    assert abs(_error(other, forced[0]) - arx_run0) < 0.05  # measured 0.790 against 0.807 mm
