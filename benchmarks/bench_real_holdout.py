"""Open-loop prediction of the real robot's held-out runs: the SSM against linear ARX baselines.

Splits (the bundled real data, ssmpc/data/sorolaser_real; decays 0-7 always in the SSM's training set):

* ``run_held_out``: fit on one 120 s forced run, predict the other over its whole length from
  its first samples, and the other way round. Besides the mean error and NMTE, each model's mean
  error vector over the run (``bias_mm``) and the mean error with that constant removed
  (``debiased_mean_error_mm``) are reported: on these data every model's prediction of the
  held-out run is off by a constant of 0.4-0.8 mm (z and y), with opposite signs when the runs
  swap roles (the rest pose drifts during each run, differently in each).
* ``half_held_out``: fit on one run and one half of the other, predict the other half.
* ``decays_held_out``: decays 8 and 9 (SSM fitted on run 0).
* ``ablation`` (each run held out in turn, like ``run_held_out``): every surrogate kind with its
  shared hyper-parameters (:data:`ssmpc.models.defaults.FIT_DEFAULTS`), the paper-plain SSM (no
  input lag, C_r by ridge regression: the reproduce's ``SSM-MPC-plain``) and the two ARX models.
  All get the same decays and run; with one training run no dead time can be chosen by held-out
  prediction across runs, so these models are fitted without one. The ``+path`` rows (the
  paper-plain SSM, Koopman, CC and the plain ARX with the shared input path: a dead time and a
  first-order lag on the inputs) choose dead time and lag together on the training run alone:
  :func:`ssmpc.models.delay.select_input_path` with the run's two halves as the folds (fit on one
  half, predict the other, and the reverse), then a refit on the whole run. ARX cannot restart
  from a measured state, so its halves are scored open loop over the whole half (the surrogates:
  restarted every 1 s, as in the reproduce's search).

Models: the default ``SSMModel``; ``ARXBaseline()`` (linear, one delay: the issue's yardstick);
``ARXBaseline(creep_time_constants=(0.5, 3.0))`` (the same input features as the SSM's creep).

    python benchmarks/bench_real_holdout.py [--data DIR] [--ablation] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.datasets import Trajectory, read_real_npz, real_data_path
from ssmpc.models import model_class, prediction_errors
from ssmpc.models.arx import ARXBaseline
from ssmpc.models.base import delay_inputs
from ssmpc.models.defaults import fit_defaults
from ssmpc.models.delay import INPUT_LAG_GRID, MAX_INPUT_DELAY, select_input_path
from ssmpc.models.input_path import lag_trajectory
from ssmpc.models.ssm import SSMModel

REAL = real_data_path()
SKIP = 2  # the first samples are measured (SSM: delay embedding, ARX: one delay)


def _scores(test: Trajectory, predicted: Trajectory) -> dict[str, Any]:
    figures = prediction_errors([test], [predicted], skip=SKIP)
    error = (test.measurements - predicted.measurements)[SKIP:]
    error = error[np.all(np.isfinite(error), axis=1)]
    bias = error.mean(axis=0)
    return {
        "mean_error_mm": figures["mean_error_mm"],
        "nmte_percent": figures["nmte_percent"],
        "bias_mm": bias.tolist(),
        "debiased_mean_error_mm": float(np.mean(np.linalg.norm(error - bias, axis=1))),
    }


def _models(decays: list[Trajectory], forced: list[Trajectory]) -> dict[str, Any]:
    return {
        "ssm": SSMModel().fit(decays, forced),
        "arx": ARXBaseline().fit(forced),
        "arx_same_features": ARXBaseline(creep_time_constants=(0.5, 3.0), ridge=1e-6).fit(forced),
    }


def _ablation_models(decays: list[Trajectory], forced: list[Trajectory]) -> dict[str, Any]:
    from ssmpc.results.comparison import ABLATION_VARIANTS

    kind, changes, _ = ABLATION_VARIANTS["SSM-MPC-plain"]
    models = {k: model_class(k)(**fit_defaults(k)).fit(decays, forced) for k in ("ssm", "koopman", "cc")}
    models["ssm_plain"] = model_class(kind)(**(fit_defaults(kind) | changes)).fit(decays, forced)
    return models | {
        "arx": ARXBaseline().fit(forced),
        "arx_same_features": ARXBaseline(creep_time_constants=(0.5, 3.0), ridge=1e-6).fit(forced),
    }


def _halves(run: Trajectory) -> list[tuple[list[Trajectory], list[Trajectory]]]:
    n = run.n_samples // 2
    first, second = run.slice(0, n), run.slice(n)
    return [([first], [second]), ([second], [first])]


class _PathARX:
    """The plain ARX model behind the shared input path's dead time and lag (its inputs delayed,
    then lagged); both chosen on the halves of the training run."""

    def __init__(self, run: Trajectory) -> None:
        def fit(train: Trajectory, steps: int, tau: float) -> ARXBaseline:
            return ARXBaseline().fit([lag_trajectory(delay_inputs(train, steps), tau)])

        def score(steps: int, tau: float) -> float:
            errors = []
            for (train,), (test,) in _halves(run):
                arx = fit(train, steps, tau)
                predicted = arx.predict(lag_trajectory(delay_inputs(test, steps), tau))
                errors.append(prediction_errors([test], [predicted], skip=SKIP)["mean_error_mm"])
            return float(np.mean(errors))

        scores = {(d, tau): score(d, tau) for d in (0, 1, 2, 3) for tau in INPUT_LAG_GRID}
        best = min(scores, key=lambda p: scores[p])
        while best[0] == max(d for d, _ in scores) and best[0] < MAX_INPUT_DELAY:
            scores |= {(best[0] + 1, tau): score(best[0] + 1, tau) for tau in INPUT_LAG_GRID}
            best = min(scores, key=lambda p: scores[p])
        self.input_delay_, self.input_lag = best
        self.arx = fit(run, *best)

    def predict(self, trajectory: Trajectory) -> Trajectory:
        shifted = lag_trajectory(delay_inputs(trajectory, self.input_delay_), self.input_lag)
        return self.arx.predict(shifted).replace(inputs=trajectory.inputs)


def _path_models(decays: list[Trajectory], run: Trajectory) -> dict[str, Any]:
    """The ``+path`` rows: the paper-plain SSM, Koopman, CC and ARX with the shared input path."""
    from ssmpc.results.comparison import ABLATION_VARIANTS

    models: dict[str, Any] = {}
    for name, (kind, changes, _) in {
        "ssm_plain+path": ABLATION_VARIANTS["SSM-MPC-plain+path"],
        "koopman+path": ABLATION_VARIANTS["LK-MPC+path"],
        "cc+path": ABLATION_VARIANTS["CC-MPC+path"],
    }.items():
        config = fit_defaults(kind) | changes
        models[name], _ = select_input_path(kind, config, decays, [run], folds=_halves(run))
    models["arx+path"] = _PathARX(run)
    return models


def _path_choice(model: Any) -> dict[str, Any]:
    return {"input_delay": int(model.input_delay_), "input_lag_s": float(model.input_lag)}


def run(data: Path, ablation: bool = False) -> dict[str, Any]:
    decays, forced = read_real_npz(data / "decays.npz"), read_real_npz(data / "forced.npz")
    if len(decays) < 10 or len(forced) < 2:
        raise ValueError(
            f"{data}: expected 10 decays and 2 forced runs; received {len(decays)}, {len(forced)}"
        )
    out: dict[str, Any] = {"run_held_out": {}, "half_held_out": {}}
    start = time.perf_counter()
    for held in (1, 0):
        test = forced[held]
        models = _models(decays[:8], [forced[1 - held]])
        scores = {name: _scores(test, m.predict(test)) for name, m in models.items()}
        out["run_held_out"][f"run{held}"] = scores
        if held == 1:
            ssm = models["ssm"]  # fitted on run0, as in tests/test_ssm_real.py
        n = test.n_samples // 2
        for half, (train_part, test_part) in {
            "second": (test.slice(0, n), test.slice(n)),
            "first": (test.slice(n), test.slice(0, n)),
        }.items():
            models = _models(decays[:8], [forced[1 - held], train_part])
            out["half_held_out"][f"run{held}_{half}_half"] = {
                name: _scores(test_part, m.predict(test_part)) for name, m in models.items()
            }
    if ablation:
        out["ablation"] = {}
        for held in (1, 0):
            test = forced[held]
            models = _ablation_models(decays[:8], [forced[1 - held]])
            models |= _path_models(decays[:8], forced[1 - held])
            scores = {name: _scores(test, m.predict(test)) for name, m in models.items()}
            for name, model in models.items():
                if name.endswith("+path"):
                    scores[name] |= _path_choice(model)
            out["ablation"][f"run{held}"] = scores
    held_decays = decays[8:]
    out["decays_held_out"] = prediction_errors(held_decays, [ssm.predict(d) for d in held_decays], skip=SKIP)
    out["seconds"] = time.perf_counter() - start
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REAL, help="folder with decays.npz and forced.npz")
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also every model kind, the paper-plain SSM and the shared input path's rows (slower)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(args.data, ablation=args.ablation)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for split in ("run_held_out", "half_held_out", "ablation"):
        if split not in result:
            continue
        print(f"{split}: mean error mm (NMTE %) | with the run's constant offset removed | offset x, y, z mm")
        for case, models in result[split].items():
            for name, s in models.items():
                bias = ", ".join(f"{v:+.2f}" for v in s["bias_mm"])
                path = (
                    f" | d={s['input_delay']}, lag {1e3 * s['input_lag_s']:.0f} ms"
                    if "input_lag_s" in s
                    else ""
                )
                print(
                    f"  {case:<18} {name:<18} {s['mean_error_mm']:.3f} ({s['nmte_percent']:.1f} %)"
                    f" | {s['debiased_mean_error_mm']:.3f} | {bias}{path}"
                )
    d = result["decays_held_out"]
    print(f"decays 8, 9 held out (SSM): {d['mean_error_mm']:.3f} mm, NMTE {d['nmte_percent']:.1f} %")
    print(f"({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
