"""Fit-time benchmark of a surrogate model on 18 decays + forced runs.

Default data: the real robot's 10 decays, extended to 18 by reusing 8 of them with 0.01 mm
noise, plus both 120 s forced runs. ``--decays/--forced`` take any dataset files instead (e.g.
those written by ``ssmpc collect``). Prints a table, or JSON with ``--json``.

    python benchmarks/bench_fit.py [--kind ssm] [--procedure default|class] [--repeat 3]
        [--set key=value] [--json] [--decays PATH ... --forced PATH ...] [--holdout]
        [--input-delay N|auto] [--truth-decays PATH --truth-forced PATH] [--trim SECONDS]

``--procedure default`` (the default) fits the model the way every controller's is
(:func:`ssmpc.models.delay.fit_model`: the shared fitting defaults, the kind's default input path,
the dead time searched), so the fit time includes choosing the input path; ``--procedure class``
fits the model class alone (``--set`` then changes the class defaults).
``--holdout`` also fits on every decay but every third and on every other forced run and
reports the open-loop errors of the held-out ones (whole trajectories and restarted every 0.5 s),
and those of linear ARX baselines with one and two delays on the same forced split, given the
model's input dead time; with ``--procedure class``, ``--input-delay auto`` or N fits the
held-out model by ``fit_model`` with the kind's own input path (0, the default: the class alone);
``--truth-*`` (the same runs recorded by a noise-free tracker) scores the predictions against the
truth; ``--trim`` drops the first seconds of every decay (release transient) before all of it.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from ssmpc.cli.common import model_label
from ssmpc.cli.model_commands import parse_settings
from ssmpc.datasets import Trajectory, read_real_npz, read_trajectories, real_data_path
from ssmpc.models import model_class, prediction_errors
from ssmpc.models.arx import ARXBaseline
from ssmpc.models.defaults import fit_defaults
from ssmpc.models.delay import delay_inputs, fit_model

REAL = real_data_path()


def default_data(n_decays: int = 18) -> tuple[list, list]:
    decays = read_real_npz(REAL / "decays.npz")
    rng = np.random.default_rng(0)
    extra = [
        d.replace(measurements=d.measurements + rng.normal(0, 0.01, d.measurements.shape))
        for d in decays[: max(0, n_decays - len(decays))]
    ]
    return decays + extra, read_real_npz(REAL / "forced.npz")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="ssm")
    parser.add_argument(
        "--procedure",
        choices=("default", "class"),
        default="default",
        help="default: fit_model, as every controller's model (input path and dead time chosen); "
        "class: the model class alone",
    )
    parser.add_argument("--decays", nargs="*", default=None)
    parser.add_argument("--forced", nargs="*", default=None)
    parser.add_argument(
        "--repeat", type=int, default=None, help="fits timed (default: 1 with --procedure default, else 3)"
    )
    parser.add_argument("--set", action="append", default=[], dest="settings")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--holdout", action="store_true")
    parser.add_argument("--truth-decays", default=None)
    parser.add_argument("--truth-forced", default=None)
    parser.add_argument("--trim", type=float, default=0.0)
    parser.add_argument(
        "--input-delay",
        default=None,
        help="holdout with --procedure class: 'auto' fits the model by ssmpc.models.delay.fit_model with "
        "its own input path (dead time searched) and gives the ARX baselines the same dead time; N fixes it",
    )
    args = parser.parse_args(argv)
    if args.procedure == "default" and args.input_delay is not None:
        parser.error("--input-delay is for --procedure class (the default procedure searches the dead time)")
    if args.repeat is None:
        args.repeat = 1 if args.procedure == "default" else 3
    if args.decays:
        decays = [t for p in args.decays for t in read_trajectories(p)]
        forced = [t for p in (args.forced or []) for t in read_trajectories(p)]
        source = "files"
    else:
        decays, forced = default_data()
        source = "sorolaser_real (10 decays + 8 noisy copies, 2 forced runs)"
    truth_decays = read_trajectories(args.truth_decays) if args.truth_decays else None
    truth_forced = read_trajectories(args.truth_forced) if args.truth_forced else None
    if args.trim > 0:

        def trim(t: Trajectory) -> Trajectory:
            return t.slice(int(np.searchsorted(t.time, t.time[0] + args.trim - 1e-9)))

        decays = [trim(t) for t in decays]
        truth_decays = [trim(t) for t in truth_decays] if truth_decays else None
    config = parse_settings(args.settings, args.kind)
    if args.procedure == "default":
        config = fit_defaults(args.kind) | config
    times = []
    model = None
    for _ in range(args.repeat):
        start = time.perf_counter()
        if args.procedure == "default":
            model, _ = fit_model(args.kind, decays, forced, config)
        else:
            model = model_class(args.kind)(**config).fit(decays, forced)
        times.append(time.perf_counter() - start)
    result = {
        "kind": args.kind,
        "procedure": args.procedure,
        "label": model_label(model) if model is not None else args.kind,
        "data": source,
        "n_decays": len(decays),
        "n_forced": len(forced),
        "n_samples": int(sum(t.n_samples for t in decays + forced)),
        "config": config,
        "fit_seconds_min": float(np.min(times)),
        "fit_seconds_median": float(np.median(times)),
        "repeat": args.repeat,
        "summary": model.summary() if model is not None else None,
        "machine": platform.processor() or platform.machine(),
    }
    if args.holdout:
        if args.procedure == "default":
            delay: int | str = "default"
        else:
            delay = args.input_delay if args.input_delay == "auto" else int(args.input_delay or 0)
        result["holdout"] = holdout(args.kind, config, decays, forced, truth_decays, truth_forced, delay)
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(
            f"{result['label']} ({args.procedure} procedure): fit on {len(decays)} decays + "
            f"{len(forced)} forced runs "
            f"({result['n_samples']} samples): "
            f"min {result['fit_seconds_min']:.2f} s, median {result['fit_seconds_median']:.2f} s"
        )
        summary = result["summary"] or {}
        print(
            "  state "
            + ", ".join(
                f"{key} {summary[key]}"
                for key in ("n_state", "input_lag", "input_features", "creep_time_constants")
                if key in summary
            )
        )
        for name, figures in result.get("holdout", {}).items():
            if name.startswith("held_out"):
                print(f"  {name}: " + ", ".join(f"{k} {v:.4g}" for k, v in figures.items()))
    return 0


def holdout(
    kind: str,
    config: dict,
    decays: list,
    forced: list,
    truth_decays: list | None,
    truth_forced: list | None,
    input_delay: int | str = "default",
) -> dict:
    """Fit on all but every third decay and every other forced run; errors of the held-out ones.
    ``input_delay``: ``"default"`` fits it by :func:`ssmpc.models.delay.fit_model` with the kind's
    default input path (the controllers' procedure); 0 fits the model class directly; ``"auto"`` or
    N by ``fit_model`` with the kind's own input path; the ARX baselines get the model's dead time."""
    test_d = list(range(0, len(decays), 3))
    train_d = [i for i in range(len(decays)) if i % 3]
    test_f = list(range(0, len(forced), 2))
    train_f = [i for i in range(len(forced)) if i % 2]
    start = time.perf_counter()
    train = [decays[i] for i in train_d], [forced[i] for i in train_f]
    if input_delay == "default":
        model, _ = fit_model(kind, *train, config)
    elif input_delay == 0:
        model = model_class(kind)(**config).fit(*train)
    else:
        model, _ = fit_model(kind, *train, config, input_delay=input_delay, input_path="own")
    dead_time = int(getattr(model, "input_delay_", 0))
    out = {"fit_seconds": time.perf_counter() - start, "summary": model.summary(), "input_delay": dead_time}
    skip = model.n_history_
    for name, data, truth, index in (
        ("decays", decays, truth_decays, test_d),
        ("forced", forced, truth_forced, test_f),
    ):
        if not index:
            continue
        held = [data[i] for i in index]
        for horizon in (None, 0.5):
            predicted = [model.predict(t, horizon=horizon) for t in held]
            tag = f"held_out_{name}" + ("" if horizon is None else f"_horizon_{horizon:g}s")
            out[tag] = prediction_errors(held, predicted, skip=skip)
            if truth is not None:
                out[tag + "_vs_truth"] = prediction_errors([truth[i] for i in index], predicted, skip=skip)
    held_f, train_f_runs = [forced[i] for i in test_f], [forced[i] for i in train_f]
    if held_f and train_f_runs and all(t.inputs is not None for t in forced):
        # the linear ARX baselines on the same forced split (dropped frames interpolated)
        # (with the model's input dead time, if it has one)
        for delays in (1, 2):
            arx = ARXBaseline(delays=delays).fit([delay_inputs(_filled(t), dead_time) for t in train_f_runs])
            predicted = [arx.predict(delay_inputs(_filled(t), dead_time)) for t in held_f]
            out[f"held_out_forced_arx_{delays}_delay"] = prediction_errors(held_f, predicted, skip=skip)
    return out


def _filled(trajectory: Trajectory) -> Trajectory:
    """Dropped frames (NaN rows) interpolated linearly per channel."""
    y = np.array(trajectory.measurements, dtype=float)
    good = np.all(np.isfinite(y), axis=1)
    if good.all() or good.sum() < 2:
        return trajectory
    t = trajectory.time
    for c in range(y.shape[1]):
        y[~good, c] = np.interp(t[~good], t[good], y[good, c])
    return trajectory.replace(measurements=y)


if __name__ == "__main__":
    raise SystemExit(main())
