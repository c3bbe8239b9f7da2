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
* ``ablation`` (each run held out in turn, like ``run_held_out``): the default SSM, every surrogate
  kind on its own input path with its shared hyper-parameters
  (:data:`ssmpc.models.defaults.FIT_DEFAULTS`; ``ssm_own``: the SSM with C_r refined on the
  simulation error but no input path), the paper-plain SSM (C_r by ridge regression: the
  reproduce's ``SSM-MPC-plain``) and the two ARX models. All get the same decays and run; with one
  training run no dead time can be chosen by held-out prediction across runs, so the own-path
  models are fitted without one. The ``+path`` rows (the
  paper-plain SSM, Koopman, CC and the plain ARX with the shared input path: a dead time and a
  first-order lag on the inputs) choose dead time and lag together on the training run alone:
  :func:`ssmpc.models.delay.select_input_path` with the run's two halves as the folds (fit on one
  half, predict the other, and the reverse), then a refit on the whole run. ARX cannot restart
  from a measured state, so its halves are scored open loop over the whole half (the surrogates:
  restarted every 1 s, as in the reproduce's search). The ``+path+creep`` rows (the same four
  models) add the full path's |u| features (by the signed-inputs rule: every input swings both
  ways about rest) and creep filters (none or 0.5/3 s: the smallest set within 5 % of the best score on the
  same halves) at the chosen dead time and lag (:data:`ssmpc.models.defaults.FULL_PATH`). CC
  cannot take either (its input map comes from the input names); its row reports them unavailable.

Models: the default SSM (``fit_model("ssm", ...)``: behind the full shared input path, dead time,
lag, features and creep set chosen on the training run's halves, or on the run and the half with
two); ``ARXBaseline()`` (linear, one delay: the issue's yardstick);
``ARXBaseline(creep_time_constants=(0.5, 3.0))`` (the same input features as the path's creep).

    python benchmarks/bench_real_holdout.py [--data DIR] [--ablation [--path-only]] [--json]

``--path-only`` keeps only the ablation's ``+path`` and ``+path+creep`` rows (and skips the other
splits).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.datasets import Trajectory, read_real_npz, real_data_path
from ssmpc.io import to_jsonable
from ssmpc.models import model_class, prediction_errors
from ssmpc.models.arx import ARXBaseline
from ssmpc.models.base import delay_inputs
from ssmpc.models.defaults import FULL_PATH, fit_defaults
from ssmpc.models.delay import (
    INPUT_LAG_GRID,
    MAX_INPUT_DELAY,
    check_path_options,
    fit_model,
    parsimonious_choice,
    run_halves,
    select_input_path,
)
from ssmpc.models.input_path import lag_trajectory, path_trajectory
from ssmpc.models.path_inputs import (
    PathFilters,
    choose_input_features,
    creep_label,
    input_scale,
    rest_input,
)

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


def _default_ssm(decays: list[Trajectory], forced: list[Trajectory]) -> Any:
    """The default SSM, fitted as ``ssmpc fit ssm`` does (one run: the path chosen on its halves)."""
    return fit_model("ssm", decays, forced)[0]


def _models(decays: list[Trajectory], forced: list[Trajectory]) -> dict[str, Any]:
    return {
        "ssm": _default_ssm(decays, forced),
        "arx": ARXBaseline().fit(forced),
        "arx_same_features": ARXBaseline(creep_time_constants=(0.5, 3.0), ridge=1e-6).fit(forced),
    }


def _ablation_models(decays: list[Trajectory], forced: list[Trajectory]) -> dict[str, Any]:
    from ssmpc.results.comparison import ABLATION_VARIANTS

    plain = ABLATION_VARIANTS["SSM-MPC-plain"]
    kind, changes = plain.kind, plain.changes
    models = {"ssm": _default_ssm(decays, forced)}
    models |= {k: model_class(k)(**fit_defaults(k)).fit(decays, forced) for k in ("koopman", "cc")}
    models["ssm_own"] = model_class("ssm")(**fit_defaults("ssm")).fit(decays, forced)
    models["ssm_plain"] = model_class(kind)(**(fit_defaults(kind) | changes)).fit(decays, forced)
    return models | {
        "arx": ARXBaseline().fit(forced),
        "arx_same_features": ARXBaseline(creep_time_constants=(0.5, 3.0), ridge=1e-6).fit(forced),
    }


class _PathARX:
    """The plain ARX model behind the shared input path's dead time and lag (its inputs delayed,
    then lagged); both chosen on the halves of the training run. With ``path_options`` (the full
    path) the features follow the rule and the creep set is chosen on the same halves afterwards,
    as :func:`ssmpc.models.delay.select_input_path` does for the surrogates."""

    def __init__(
        self, run: Trajectory, decays: list[Trajectory] | None = None, path_options: dict | None = None
    ) -> None:
        def fit(train: Trajectory, steps: int, tau: float, path: PathFilters | None) -> ARXBaseline:
            return ARXBaseline().fit([self._inputs(train, steps, tau, path)])

        def score(steps: int, tau: float, path: PathFilters | None = None) -> float:
            errors = []
            for (train,), (test,) in run_halves(run):
                arx = fit(train, steps, tau, path)
                predicted = arx.predict(self._inputs(test, steps, tau, path))
                errors.append(prediction_errors([test], [predicted], skip=SKIP)["mean_error_mm"])
            return float(np.mean(errors))

        scores = {(d, tau): score(d, tau) for d in (0, 1, 2, 3) for tau in INPUT_LAG_GRID}
        best = min(scores, key=lambda p: scores[p])
        while best[0] == max(d for d, _ in scores) and best[0] < MAX_INPUT_DELAY:
            scores |= {(best[0] + 1, tau): score(best[0] + 1, tau) for tau in INPUT_LAG_GRID}
            best = min(scores, key=lambda p: scores[p])
        self.input_delay_, self.input_lag = best
        self.path: PathFilters | None = None
        self.choice: dict[str, Any] = {}
        if path_options:
            requested, grid = check_path_options(path_options)
            rest = rest_input(decays or [], run.n_inputs)
            scale = input_scale([run], rest)
            features = choose_input_features(requested, [run], rest, scale)
            paths = [PathFilters(self.input_lag, features, taus, rest, scale) for taus in grid]
            creep_scores = [
                scores[best] if features == "linear" and not p.taus else score(*best, p) for p in paths
            ]
            self.path = paths[parsimonious_choice(grid, creep_scores)]
            self.choice = {
                "input_features": features,
                "creep_time_constants": list(self.path.taus),
                "creep_scores_mm": {creep_label(t): v for t, v in zip(grid, creep_scores, strict=True)},
            }
        self.arx = fit(run, *best, self.path)

    @staticmethod
    def _inputs(trajectory: Trajectory, steps: int, tau: float, path: PathFilters | None) -> Trajectory:
        shifted = delay_inputs(trajectory, steps)
        if path is None or (path.features == "linear" and not path.taus):
            return lag_trajectory(shifted, tau)
        return path_trajectory(shifted, path)

    def predict(self, trajectory: Trajectory) -> Trajectory:
        shifted = self._inputs(trajectory, self.input_delay_, self.input_lag, self.path)
        return self.arx.predict(shifted).replace(inputs=trajectory.inputs, input_names=trajectory.input_names)


def _path_models(decays: list[Trajectory], run: Trajectory) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``+path`` and ``+path+creep`` rows: the paper-plain SSM, Koopman, CC and ARX with the
    shared input path (lag only, and the full path); returns the models and each one's choices."""
    from ssmpc.results.comparison import ABLATION_VARIANTS

    models: dict[str, Any] = {}
    choices: dict[str, Any] = {}
    for name, variant in {
        "ssm_plain+path": ABLATION_VARIANTS["SSM-MPC-plain+path"],
        "koopman+path": ABLATION_VARIANTS["LK-MPC+path"],
        "cc+path": ABLATION_VARIANTS["CC-MPC+path"],
        "ssm_plain+path+creep": ABLATION_VARIANTS["SSM-MPC-plain+path+creep"],
        "koopman+path+creep": ABLATION_VARIANTS["LK-MPC+path+creep"],
        "cc+path+creep": ABLATION_VARIANTS["CC-MPC+path+creep"],
    }.items():
        config = fit_defaults(variant.kind) | variant.changes
        features, grid = check_path_options(variant.path_options)
        models[name], report = select_input_path(
            variant.kind, config, decays, [run], folds=run_halves(run), input_features=features,
            creep_grid=grid,
        )  # fmt: skip
        choices[name] = {"input_delay": report["input_delay"], "input_lag_s": report["input_lag"]}
        if variant.path_options:
            keys = ("input_features", "creep_time_constants", "creep_scores_mm", "unavailable")
            choices[name] |= {k: report[k] for k in keys if k in report}
    for name, arx in {
        "arx+path": _PathARX(run),
        "arx+path+creep": _PathARX(run, decays, dict(FULL_PATH)),
    }.items():
        models[name] = arx
        choices[name] = {"input_delay": arx.input_delay_, "input_lag_s": arx.input_lag, **arx.choice}
    return models, choices


def run(data: Path, ablation: bool = False, path_only: bool = False) -> dict[str, Any]:
    decays, forced = read_real_npz(data / "decays.npz"), read_real_npz(data / "forced.npz")
    if len(decays) < 10 or len(forced) < 2:
        raise ValueError(
            f"{data}: expected 10 decays and 2 forced runs; received {len(decays)}, {len(forced)}"
        )
    if path_only and not ablation:
        raise ValueError("`path_only` selects rows of the ablation; pass `ablation` too")
    out: dict[str, Any] = {"run_held_out": {}, "half_held_out": {}}
    start = time.perf_counter()
    if path_only:
        out = {"ablation": {}}
        for held in (1, 0):
            test = forced[held]
            models, choices = _path_models(decays[:8], forced[1 - held])
            scores = {name: _scores(test, m.predict(test)) | choices[name] for name, m in models.items()}
            out["ablation"][f"run{held}"] = scores
        out["seconds"] = time.perf_counter() - start
        return out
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
            path_models, choices = _path_models(decays[:8], forced[1 - held])
            models |= path_models
            scores = {
                name: _scores(test, m.predict(test)) | choices.get(name, {}) for name, m in models.items()
            }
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
    parser.add_argument(
        "--path-only",
        action="store_true",
        help="with --ablation: only the shared input path's rows (+path, +path+creep)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.path_only and not args.ablation:
        parser.error("--path-only needs --ablation")
    result = run(args.data, ablation=args.ablation, path_only=args.path_only)
    if args.json:
        print(json.dumps(to_jsonable(result), indent=2))  # inf scores as null: strict JSON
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
                if "input_features" in s:
                    creep = "/".join(f"{t:g}" for t in s["creep_time_constants"]) or "none"
                    path += f", {s['input_features']}, creep {creep}"
                print(
                    f"  {case:<18} {name:<18} {s['mean_error_mm']:.3f} ({s['nmte_percent']:.1f} %)"
                    f" | {s['debiased_mean_error_mm']:.3f} | {bias}{path}"
                )
    if "decays_held_out" in result:
        d = result["decays_held_out"]
        print(f"decays 8, 9 held out (SSM): {d['mean_error_mm']:.3f} mm, NMTE {d['nmte_percent']:.1f} %")
    print(f"({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
