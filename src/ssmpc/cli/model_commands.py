"""``ssmpc fit KIND`` and ``ssmpc predict``: learn a surrogate model from datasets, predict open loop.

Datasets are anything :func:`ssmpc.datasets.read_trajectories` reads: a file written by
``ssmpc collect`` (.h5/.hdf5/.csv) or the real robot's NPZ files (resampled to the tracker rate).
``fit`` works for every kind in :data:`ssmpc.models.MODEL_KINDS` and starts from the reproduce's
hyper-parameters (:data:`ssmpc.models.defaults.FIT_DEFAULTS`), input path
(:data:`ssmpc.models.defaults.INPUT_PATH_DEFAULTS`) and dead-time search; ``--set key=value``
overrides a hyper-parameter (the value is parsed as JSON when it can be, e.g. ``--set n_state=4``,
``--set order='"cv"'`` or simply ``--set order=cv``). The SSM goes behind the full shared input path
by default (:class:`ssmpc.models.input_path.InputPathModel`; the file's kind is then ``input_path``,
its inner kind ``ssm``): dead time and lag chosen together, ``|u|`` features when the inputs are
signed, creep filters chosen by held-out prediction. ``--input-path own`` fits the kind on its own
input path (the dead-time search only; for the SSM the paper's input handling), ``--input-path
shared`` puts any kind behind the lag-only shared path; ``--path-features`` and ``--path-creep``
set the shared path's |u| features and creep filters (on top of the SSM's default ones, or of the
lag-only path with ``--input-path shared``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.cli.common import CommandError, model_label, print_json, save_figure
from ssmpc.datasets import free_decay, read_trajectories
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models import MODEL_KINDS, load_model, model_class, prediction_errors, save_model
from ssmpc.models.defaults import default_input_path, fit_defaults
from ssmpc.models.delay import fit_model
from ssmpc.models.prediction import training_fit_warning

__all__ = ["register", "parse_settings"]


def register(subparsers: argparse._SubParsersAction) -> None:
    fit = subparsers.add_parser("fit", help="fit a surrogate model to decays and forced runs")
    fit.add_argument("kind", choices=sorted(MODEL_KINDS), help="model kind")
    fit.add_argument("--decays", required=True, nargs="+", metavar="PATH", help="dataset(s) of free decays")
    fit.add_argument("--forced", nargs="*", default=[], metavar="PATH", help="dataset(s) of forced runs")
    fit.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz)")
    fit.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="settings", help="hyper-parameter"
    )
    fit.add_argument(
        "--input-delay",
        default="auto",
        type=_input_delay,
        metavar="auto|N",
        help="input dead time in samples, or 'auto' to choose it by held-out forced-run prediction",
    )
    fit.add_argument(
        "--input-path",
        default=None,
        choices=("own", "shared"),
        help="default: the kind's (ssm: the full shared path, as with --input-path shared "
        "--path-features auto --path-creep cv; koopman, cc: own); 'own': the kind's own input "
        "handling, the dead-time search only (ssm: the paper's, no lag, creep or |u| features); "
        "'shared': the shared input path (a first-order actuator lag in front of the model, dead "
        "time and lag chosen together by held-out forced-run prediction; needs a forced run)",
    )
    fit.add_argument(
        "--path-features",
        default=None,
        choices=("linear", "abs", "auto"),
        help="with the shared path: the inputs themselves ('linear', --input-path shared's default), "
        "with their magnitudes |u| ('abs'), or 'abs' when every input swings both ways about rest "
        "('auto', the SSM's default)",
    )
    fit.add_argument(
        "--path-creep",
        default=None,
        type=_path_creep,
        metavar="none|cv|TAU,...",
        help="with the shared path: creep filters of the inputs, time constants in s ('0.5,3'), "
        "'cv' (none or 0.5,3 s, chosen by held-out prediction; the SSM's default) or 'none' "
        "(--input-path shared's default)",
    )
    fit.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="fit on runs that stopped before their end (an aborted or crashed collection; refused "
        "by default), with a warning",
    )
    fit.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    fit.set_defaults(handler=run_fit)

    predict = subparsers.add_parser("predict", help="predict datasets open loop with a fitted model")
    predict.add_argument("--model", required=True, metavar="MODEL", help="model file (.npz)")
    predict.add_argument("--data", required=True, nargs="+", metavar="PATH", help="dataset(s) to predict")
    predict.add_argument(
        "--horizon",
        type=float,
        default=None,
        metavar="SECONDS",
        help="restart from the measured state every SECONDS (default: whole trajectories open loop)",
    )
    predict.add_argument("--plot", metavar="PNG", default=None, help="plot the first trajectory's prediction")
    predict.add_argument("--json", action="store_true", help="print the errors as JSON on stdout")
    predict.set_defaults(handler=run_predict)


def _input_delay(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 0; received {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 0; received {text!r}")
    return value


def _path_creep(text: str) -> tuple[float, ...] | str:
    if text in ("cv", "none"):
        return text if text == "cv" else ()
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or not all(np.isfinite(v) and v > 0 for v in values) or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(
            "expected 'none', 'cv' or distinct time constants in s > 0 separated by commas; "
            f"received {text!r}"
        )
    return values


def _path_options(args: argparse.Namespace) -> dict[str, Any] | None:
    """``fit_model``'s ``path_options`` from ``--path-features`` and ``--path-creep`` (None: neither
    given); they need the shared path, asked for or the kind's default."""
    given = {
        "--path-features": args.path_features,
        "--path-creep": args.path_creep,
    }
    used = [flag for flag, value in given.items() if value is not None]
    if not used:
        return None
    path = args.input_path or default_input_path(args.kind)[0]
    if path != "shared":
        shown = args.input_path or f"{path} (the default of {args.kind})"
        raise CommandError(
            f"`{used[0]}` sets an option of the shared input path and needs `--input-path shared`; "
            f"received --input-path {shown}"
        )
    options: dict[str, Any] = {}
    if args.path_features is not None:
        options["input_features"] = args.path_features
    if args.path_creep is not None:
        options["creep_time_constants"] = args.path_creep
    return options


def parse_settings(settings: list[str], kind: str) -> dict[str, Any]:
    """``["key=value", ...]`` -> hyper-parameters, checked against the kind's ``get_config`` keys."""
    known = model_class(kind)().get_config()
    out: dict[str, Any] = {}
    for item in settings:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise CommandError(f"`--set` expects KEY=VALUE; received {item!r}")
        if key not in known:
            raise CommandError(
                f"`--set {key}`: unknown hyper-parameter of {kind!r}; expected one of {sorted(known)}"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key] = value
    return out


def _read(paths: list[str], what: str) -> list[Trajectory]:
    trajectories: list[Trajectory] = []
    for path in paths:
        found = read_trajectories(path)
        if not found:
            raise CommandError(f"`--{what}` {path}: the dataset holds no trajectories")
        trajectories.extend(found)
    return trajectories


def _name(trajectory: Trajectory, index: int) -> str:
    meta = trajectory.metadata
    return str(meta.get("name", meta.get("trajectory_id", index)))


def run_fit(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix != ".npz":
        raise CommandError(f"`--out` must end in .npz; received {out.name!r}")
    # the reproduce's hyper-parameters, then the user's changes on top
    config = fit_defaults(args.kind) | parse_settings(args.settings, args.kind)
    path_options = _path_options(args)
    decays = _read(args.decays, "decays")
    forced = _read(args.forced, "forced")
    warnings_: list[str] = _incomplete_runs(decays, forced, args.allow_incomplete)
    start = time.perf_counter()
    if args.input_path == "shared" and not forced:
        raise CommandError(
            "`--input-path shared` chooses the dead time and lag on held-out forced runs and needs at "
            "least 1 `--forced` run (one run: its halves); received 0"
        )
    if args.kind == "input_path" and args.input_path == "shared":
        raise CommandError(
            "`--input-path shared` takes the inner kind (ssm, koopman, cc); received input_path"
        )
    model, delay_report = fit_model(
        args.kind,
        decays,
        forced,
        config,
        input_delay=args.input_delay,
        input_path=args.input_path,
        path_options=path_options,
    )
    seconds = time.perf_counter() - start
    save_model(out, model)
    training_errors, warning = training_fit_warning(model, forced)
    if warning is not None:
        warnings_.append(warning)
    held = [t for t in decays if free_decay(t) is not t]
    result = {
        "kind": model.kind,
        "model": str(out),
        "fit_seconds": seconds,
        "n_decays": len(decays),
        "n_forced": len(forced),
        "config": model.get_config(),
        "input_delay": delay_report,
        "summary": model.summary(),
        "decays_cut_at_release": len(held),
        "training_forced_errors": training_errors,
        "warnings": warnings_,
    }
    if model.kind != args.kind:
        result["inner_kind"] = args.kind
    for line in warnings_:
        print(f"ssmpc fit: warning: {line}", file=sys.stderr)
    if args.json:
        print_json(result)
    else:
        if held:
            print(f"  {len(held)} decays hold a pull before their release: fitted from the release on")
        print(
            f"fitted a {args.kind} model{' behind the shared input path' if model.kind != args.kind else ''} "
            f"on {len(decays)} decays and {len(forced)} forced runs "
            f"in {seconds:.2f} s"
        )
        if delay_report.get("input_path") == "shared":
            creep = delay_report.get("creep_time_constants") or []
            features = delay_report.get("input_features", "linear")
            print(
                f"  input path: dead time {delay_report['input_delay']} samples, lag "
                f"{1000 * delay_report['input_lag']:g} ms, features {features}, "
                f"creep {', '.join(f'{t:g} s' for t in creep) if creep else 'none'}"
            )
            for option, why in delay_report.get("unavailable", {}).items():
                print(f"  {option}: not used ({why})")
        if training_errors is not None:
            print(
                f"  own training forced runs, open loop: mean tip error "
                f"{training_errors['mean_error_mm']:.3f} mm, NMTE {training_errors['nmte_percent']:.1f} %"
            )
        print(f"  state dimension {model.n_state_}, wrote {out}")
    return 0


def _incomplete_runs(decays: list[Trajectory], forced: list[Trajectory], allow: bool) -> list[str]:
    """Runs that stopped before their end: refused (a CommandError naming them) unless ``allow``,
    then one warning line."""
    bad = [
        f"{group}[{i}] {_name(t, i)!r} ({t.metadata.get('aborted') or 'the writer never closed'})"
        for group, runs in (("decays", decays), ("forced", forced))
        for i, t in enumerate(runs)
        if t.metadata.get("incomplete")
    ]
    if not bad:
        return []
    listed = "; ".join(bad[:4]) + (f"; and {len(bad) - 4} more" if len(bad) > 4 else "")
    if not allow:
        raise CommandError(
            f"{len(bad)} run(s) stopped before their end: {listed}. Collect them again, leave them out, "
            "or pass --allow-incomplete to fit on what was recorded"
        )
    return [f"fitting on {len(bad)} run(s) that stopped before their end (--allow-incomplete): {listed}"]


def run_predict(args: argparse.Namespace) -> int:
    if args.horizon is not None and not (np.isfinite(args.horizon) and args.horizon > 0):
        raise CommandError(f"`--horizon` must be a positive number of seconds; received {args.horizon}")
    model = load_model(args.model)
    data = _read(args.data, "data")
    predicted, rows = [], []
    for index, trajectory in enumerate(data):
        try:
            p = model.predict(trajectory, horizon=args.horizon)
        except ValueError as error:
            if "inf" in str(error):
                raise CommandError(
                    f"the {model_label(model)} model's open-loop prediction of trajectory "
                    f"{_name(trajectory, index)!r} "
                    "diverged; try a shorter --horizon or a lower model order"
                ) from error
            raise
        predicted.append(p)
        one = prediction_errors([trajectory], [p], skip=model.n_history_)
        rows.append({"name": _name(trajectory, index), **one})
    errors = prediction_errors(data, predicted, skip=model.n_history_)
    result = {
        **errors,
        "n_trajectories": len(data),
        "horizon_s": args.horizon,
        "model_kind": model.kind,
        "trajectories": rows,
    }
    if args.plot:
        from ssmpc.models.ssm.plots import plot_prediction

        fig, ax = plot_prediction(data[0], predicted[0])
        error = rows[0]["mean_error_mm"]
        ax.set_title(f"{model_label(model)}: {rows[0]['name']} (mean error {error:.2f} mm)")
        save_figure(fig, args.plot, dpi=120)
        result["plot"] = str(args.plot)
    if args.json:
        print_json(result)
    else:
        print(
            f"{len(data)} trajectories, {errors['n_samples']} samples: "
            f"mean error {errors['mean_error_mm']:.3f} mm, "
            f"RMSE {errors['rmse_mm']:.3f} mm, NMTE {errors['nmte_percent']:.2f} %"
        )
    return 0
