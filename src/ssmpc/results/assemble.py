"""Turn the cached task records of ``ssmpc reproduce`` into the results (see :mod:`ssmpc.results.schema`)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.datasets import atomic_path
from ssmpc.results.comparison import CONTROLLERS, MODEL_CONFIGS, TRACKING_KEYS
from ssmpc.results.schema import PAPER, SCHEMA_VERSION

__all__ = ["assemble_results", "load_design_models", "prediction_comparison", "evaluate_goals"]

PREDICTION_KEYS = ("mean_error_mm", "rmse_mm", "nmte_percent", "n_samples")


def _nanmean(values: Sequence[float]) -> float:
    array = np.array([np.nan if v is None else v for v in values], float)
    return float(np.nanmean(array)) if np.any(np.isfinite(array)) else float("nan")


def _spread(references: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Median over the references and the worst one (a single diverging run dominates a mean)."""
    means = {
        k: np.nan if v["mean_error_mm"] is None else float(v["mean_error_mm"]) for k, v in references.items()
    }
    finite = {k: v for k, v in means.items() if np.isfinite(v)}
    if not finite:
        return {"median_error_mm": float("nan"), "worst_reference": None, "worst_error_mm": float("nan")}
    worst = max(finite, key=lambda k: finite[k])
    return {
        "median_error_mm": float(np.median(list(finite.values()))),
        "worst_reference": worst,
        "worst_error_mm": finite[worst],
    }


def load_design_models(control: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``{controller: fitted model}`` of one design's control records (their saved model files)."""
    from ssmpc.models import load_model

    return {c: load_model(r["result"]["files"]["model"]) for c, r in control.items()}


def prediction_comparison(models: Mapping[str, Any], heldout: str | Path) -> Any:
    """Open-loop prediction of the held-out runs by ``models`` (labelled by controller)."""
    from ssmpc.datasets import read_trajectories
    from ssmpc.models.comparison import compare_predictions

    return compare_predictions(dict(models), read_trajectories(heldout))


def write_prediction_series(comparison: Any, path: Path) -> Path:
    """The first held-out run, measured and predicted by each model, for the report's figure
    (trajectory metadata ``series``: "measured" or the controller, with ``kind`` and ``mean_error_mm``)."""
    from ssmpc.datasets import write_trajectories

    runs = [comparison.measured[0].replace(metadata={"series": "measured"})]
    for name, kind in zip(comparison.names, comparison.kinds, strict=True):
        error = comparison.per_trajectory[name][0]["mean_error_mm"]
        runs.append(
            comparison.predicted[name][0].replace(
                metadata={"series": name, "kind": kind, "mean_error_mm": float(error)}
            )
        )
    return write_trajectories(path, runs, {"kind": "prediction_series"})


def _prediction(
    design: str, control: Mapping[str, Mapping[str, Any]], heldout: str, out_dir: Path
) -> tuple[dict, str]:
    """Cached per design (the key is the hash of its control tasks' keys): the figures per model and
    the file of the series the report plots."""
    import hashlib

    key = hashlib.sha256(json.dumps(sorted(r["key"] for r in control.values())).encode()).hexdigest()[:16]
    path = out_dir / "cache" / f"prediction-{design}-{key}.json"
    series = out_dir / "cache" / f"prediction-{design}-{key}.h5"
    if path.exists() and series.exists():
        return json.loads(path.read_text(encoding="utf-8"))["result"], str(series)
    comparison = prediction_comparison(load_design_models(control), heldout)
    write_prediction_series(comparison, series)
    result = {}
    for controller in control:
        metrics = comparison.metrics[controller]
        result[CONTROLLERS[controller]] = {k: metrics[k] for k in PREDICTION_KEYS if k in metrics} | {
            "controller": controller,
            "n_trajectories": len(comparison.measured),
        }
    from ssmpc.io import to_jsonable

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"key": key, "result": to_jsonable(result)}), encoding="utf-8")
    return result, str(series)


def _pooled_timing(control_records: Sequence[Mapping[str, Any]], deadline_ms: float) -> dict[str, Any]:
    from ssmpc.datasets import read_trajectories

    solve, prepare = [], []
    for record in control_records:
        for log in read_trajectories(record["result"]["files"]["tracking"]):
            solve.append(log.channels(["solve_ms"])[:, 0])
            has_prepare = "prepare_ms" in log.measurement_names
            prepare.append(log.channels(["prepare_ms"])[:, 0] if has_prepare else np.zeros(log.n_samples))
    times = np.concatenate(solve) if solve else np.zeros(0)
    busy = times + (np.concatenate(prepare) if prepare else np.zeros(0))
    if times.size == 0:
        return {
            "solve_ms_median": float("nan"),
            "solve_ms_p99": float("nan"),
            "deadline_misses": 0,
            "steps": 0,
            "deadline_ms": deadline_ms,
        }
    return {
        "solve_ms_median": float(np.median(times)),
        "solve_ms_p99": float(np.percentile(times, 99)),
        "prepare_ms_median": float(np.median(busy - times)),
        "deadline_misses": int(np.sum(busy > deadline_ms)),
        "steps": int(times.size),
        "deadline_ms": deadline_ms,
    }


def evaluate_goals(overall: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """The issue's goals: SSM-MPC <= 0.20 mm on the default design, <= 0.30 on the others, best of three."""
    goals = []
    default = PAPER["default_design"]
    for design, controllers in overall.items():
        ssm = controllers.get("SSM-MPC", {}).get("mean_error_mm")
        if ssm is None:
            continue
        target = 0.20 if design == default else 0.30
        goals.append(
            {
                "goal": f"SSM-MPC mean error on {design} <= {target:.2f} mm",
                "target_mm": target,
                "measured_mm": ssm,
                "met": bool(np.isfinite(ssm) and ssm <= target),
            }
        )
        others = {c: v["mean_error_mm"] for c, v in controllers.items() if c != "SSM-MPC"}
        if others:
            best = min(others, key=lambda c: others[c] if np.isfinite(others[c]) else np.inf)
            goals.append(
                {
                    "goal": f"SSM-MPC best of the controllers on {design}",
                    "target_mm": others[best],
                    "measured_mm": ssm,
                    "met": bool(
                        np.isfinite(ssm) and all(not np.isfinite(v) or ssm < v for v in others.values())
                    ),
                    "runner_up": best,
                }
            )
    return goals


def _ablation(
    control: Mapping[str, Mapping[str, Any]], variants: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """One design's ablation rows: every controller's mean / p95 tip error over the references,
    its laser spot, model configuration, input path (dead time; the shared path's lag, features and
    creep set) and the difference to SSM-MPC."""
    rows: dict[str, Any] = {}
    for controller, record in {**control, **variants}.items():
        entry = record["result"]
        refs = entry["tracking"].values()
        rows[controller] = {
            "mean_error_mm": _nanmean([r["mean_error_mm"] for r in refs]),
            "p95_error_mm": _nanmean([r["p95_error_mm"] for r in refs]),
            "laser_spot_mm": entry.get("laser_spot", {}).get("mean_error_mm"),
            "model_config": entry["model_config"],
            "input_delay": entry["input_delay"].get("input_delay"),
            "input_path": entry["input_delay"].get("input_path", "own"),
            "input_lag_s": entry["input_delay"].get("input_lag"),
            "input_features": entry["input_delay"].get("input_features"),
            "creep_time_constants_s": entry["input_delay"].get("creep_time_constants"),
            "path_unavailable": entry["input_delay"].get("unavailable"),
            "settings": entry["settings"],
        }
    reference = rows.get("SSM-MPC", {}).get("mean_error_mm")
    for row in rows.values():
        row["minus_ssm_mpc_mm"] = None if reference is None else row["mean_error_mm"] - reference
    return rows


def assemble_results(
    config: Any, tasks: Sequence[Any], records: Mapping[str, Mapping[str, Any]], out_dir: Path
) -> dict[str, Any]:
    """results.json's content from the task records (the prediction stage runs here, cached)."""
    from ssmpc.results.reproduce import software_versions
    from ssmpc.testbed import resolve_design

    tracking: dict[str, Any] = {}
    overall: dict[str, Any] = {}
    laser: dict[str, Any] = {}
    models: dict[str, Any] = {}
    prediction: dict[str, Any] = {}
    data: dict[str, Any] = {}
    ablation: dict[str, Any] = {}
    by_controller: dict[str, list] = {c: [] for c in config.controllers}
    deadline_ms = float("nan")
    from ssmpc.results.reproduce import design_label

    for source in config.designs:
        design = design_label(source)
        data[design] = records[f"collect-{design}"]["result"]
        design_tasks = [t for t in tasks if t.kind == "control" and t.design == design]
        control = {t.controller: records[t.name] for t in design_tasks if t.controller in CONTROLLERS}
        variants = {t.controller: records[t.name] for t in design_tasks if t.controller not in CONTROLLERS}
        if variants:
            ablation[design] = _ablation(control, variants)
        name = design
        deadline_ms = 1e3 / resolve_design(source).sensor.rate_hz
        tracking[name], overall[name], laser[name], models[name] = {}, {}, {}, {}
        for controller, record in control.items():
            entry = record["result"]
            by_controller[controller].append(record)
            tracking[name][controller] = {
                ref: {k: figures.get(k) for k in TRACKING_KEYS} for ref, figures in entry["tracking"].items()
            }
            refs = tracking[name][controller].values()
            paper = None
            if name == PAPER["default_design"]:
                paper = PAPER["mean_error_mm"].get(controller)
            elif controller == "SSM-MPC":
                paper = PAPER["other_designs_ssm_mean_error_mm"]
            overall[name][controller] = {
                "mean_error_mm": _nanmean([r["mean_error_mm"] for r in refs]),
                "p95_error_mm": _nanmean([r["p95_error_mm"] for r in refs]),
                "solve_ms_median": _nanmean([r["solve_ms_median"] for r in refs]),
                "paper_mean_error_mm": paper,
                **_spread(tracking[name][controller]),
            }
            spot = entry["laser_spot"]
            predicted = spot.get("predicted", {})
            laser[name][controller] = {
                k: spot[k] for k in ("mean_error_mm", "p95_error_mm", "max_error_mm", "hit_fraction")
            } | {
                "mode": spot.get("mode", "known"),
                "cost": spot.get("cost", "tip"),
                "uncompensated_mean_error_mm": spot["uncompensated"]["mean_error_mm"],
                "uncompensated_p95_error_mm": spot["uncompensated"]["p95_error_mm"],
                "tip_mean_error_mm": spot["tip"]["mean_error_mm"],
                "solve_ms_median": spot["tip"]["solve_ms_median"],
                "solve_ms_p99": spot["tip"].get("solve_ms_p99"),
                "duration_s": spot["duration_s"],
                "series_file": spot.get("series_file"),
                "settings": spot.get("settings"),
                "tumour_point_tissue_mm": spot.get("tumour_point_tissue_mm"),
                "predicted": {
                    k: predicted[k]
                    for k in ("mean_error_mm", "p95_error_mm", "max_error_mm", "hit_fraction", "series_file")
                    if k in predicted
                },
            }
            models[name][controller] = {
                "model": entry["model"],
                "model_config": entry["model_config"],
                "input_delay": entry["input_delay"],
                "settings": entry["settings"],
                "tuning": entry["tuning"],
                "fit_s": entry["fit_s"],
                "tune_s": entry["tune_s"],
                "files": entry["files"],
            }
        if control:
            prediction[name], series = _prediction(name, control, data[design]["files"]["heldout"], out_dir)
            data[design]["files"] = dict(data[design]["files"], prediction_series=series)
    timing = {c: _pooled_timing(r, deadline_ms) for c, r in by_controller.items() if r}
    extra = {"ablation": ablation} if ablation else {}
    return extra | {
        "schema_version": SCHEMA_VERSION,
        "config": config.to_dict()
        | {"model_configs": {kind: config.model_config(kind) for kind in MODEL_CONFIGS}, "paper": PAPER},
        "software": software_versions(),
        "tracking": tracking,
        "overall": overall,
        "prediction": prediction,
        "timing": timing,
        "laser_spot": laser,
        "models": models,
        "data": data,
        "goals": evaluate_goals(overall),
        "wall_time_s": float("nan"),
    }
