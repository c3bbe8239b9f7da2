"""One sweep point = one task: generate the design, collect, fit, tune, track (the reproduce's way).

A task is a plain JSON-able mapping (so any executor can ship it to any worker, no shared files
needed): the base design as a table, the point's parameter values, the testbed seed, the
references, controllers and :class:`~ssmpc.sweep.spec.PointSettings`. :func:`run_point` does the
work with the ``ssmpc reproduce`` pipeline (:func:`ssmpc.testbed.protocols.collect_all`, then
:func:`ssmpc.results.comparison.compare_controllers`) in a temporary directory of the worker;
:func:`execute_point` wraps any point function so that an exception becomes a failed record
instead of stopping the sweep.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import platform
import tempfile
import time
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ssmpc.sweep.spec import SweepSpec

__all__ = [
    "PointFunction",
    "plan_points",
    "point_design",
    "prepare_point",
    "run_point",
    "execute_point",
    "resolve_function",
]

#: A point function takes a task mapping and returns ``{"controllers": {name: {...}}, ...}``.
PointFunction = Callable[[Mapping[str, Any]], dict[str, Any]]


def resolve_function(function: PointFunction | str | None) -> tuple[PointFunction, str]:
    """The point function and its ``module:qualname`` (``None``: :func:`run_point`)."""
    if function is None:
        function = run_point
    if isinstance(function, str):
        module, _, name = function.partition(":")
        if not module or not name:
            raise ValueError(f"`point_function` must be 'module:function'; received {function!r}")
        target: Any = importlib.import_module(module)
        for part in name.split("."):
            target = getattr(target, part)
        function = target
    if not callable(function):
        raise TypeError(f"`point_function` must be callable; received {type(function).__name__}")
    return function, f"{function.__module__}:{function.__qualname__}"


def plan_points(spec: SweepSpec) -> list[dict[str, Any]]:
    """The tasks of ``spec`` in table order (design point major, seed minor)."""
    from ssmpc.testbed import resolve_design

    base = resolve_design(spec.base_design).to_dict()
    tasks = []
    for index, values in enumerate(spec.point_values()):
        for seed in spec.seeds:
            tasks.append(
                {
                    "id": f"p{index:04d}-s{seed}",
                    "index": index,
                    "seed": int(seed),
                    "values": dict(values),
                    "base_design": base,
                    "controllers": list(spec.controllers),
                    "references": list(spec.references),
                    "point": spec.point.to_dict(),
                }
            )
    return tasks


def point_design(task: Mapping[str, Any]) -> Any:
    """The :class:`~ssmpc.testbed.Design` of a task: the base with the point's design fields replaced."""
    from ssmpc.testbed.design import Design

    base = Design.from_dict(dict(task["base_design"]))
    sections: dict[str, dict[str, Any]] = {}
    for path, value in task["values"].items():
        section, field = path.split(".")
        if section != "reference":
            sections.setdefault(section, {})[field] = value
    return base.replace(name=f"{base.name}-{task['id']}", **sections)


def prepare_point(task: Mapping[str, Any], folder: Path) -> tuple[Path, Path, list[Any]]:
    """Write the point's design to ``folder``, collect its data protocols there and return the
    design file, the data folder and the references (names, or the point's amplitude's)."""
    from ssmpc.testbed.design import design_to_toml
    from ssmpc.testbed.protocols import collect_all
    from ssmpc.testbed.references import generate_reference, reference_spec

    design = point_design(task)
    seed = int(task["seed"])
    design_file = folder / "design.toml"
    design_file.write_text(design_to_toml(design), encoding="utf-8")
    collect_all(design, folder / "data", seed=seed, quick=task["point"]["protocol_quick"], progress=False)
    references: list[Any] = list(task["references"])
    amplitude = task["values"].get("reference.amplitude")
    if amplitude is not None:
        references = [
            generate_reference(
                dataclasses.replace(reference_spec(name), amplitude=float(amplitude)), design, seed
            )
            for name in references
        ]
    return design_file, folder / "data", references


def run_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """Collect, fit, tune and track one point; per controller the errors over the references."""
    from ssmpc.results.comparison import compare_controllers

    design = point_design(task)
    settings = task["point"]
    seed = int(task["seed"])
    with tempfile.TemporaryDirectory(prefix="ssmpc-sweep-") as tmp:
        design_file, data_dir, references = prepare_point(task, Path(tmp))
        out = compare_controllers(
            str(design_file),
            data_dir,
            references,
            seed=seed,
            duration=settings["duration_s"],
            tuning_duration=settings["tuning_duration_s"],
            grid={k: tuple(v) for k, v in settings["grid"].items()},
            controllers=tuple(task["controllers"]),
            progress=False,
        )
    controllers = {}
    for name, entry in out["controllers"].items():
        tracking = entry["tracking"]
        refs = list(tracking.values())
        means = [v["mean_error_mm"] for v in refs]
        controllers[name] = {
            "mean_error_mm": float(sum(means) / len(means)),
            "p95_error_mm": float(max(v["p95_error_mm"] for v in refs)),
            "references": {
                ref: {"mean_error_mm": v["mean_error_mm"], "p95_error_mm": v["p95_error_mm"]}
                for ref, v in tracking.items()
            },
            "solve_ms_median": float(max(v["solve_ms_median"] for v in refs)),
            # why a point fails: the cables at their bounds, or the model (its size, input path)
            "saturated_fraction": _finite_max(v.get("saturated_fraction") for v in refs),
            "model": entry["model"],
            "input_path": {k: v for k, v in entry["input_delay"].items() if k != "scores_mm"},
            "settings": entry["settings"],
            "fit_s": entry["fit_s"],
            "tune_s": entry["tune_s"],
        }
    return {"design": design.name, "controllers": controllers}


def _finite_max(values: Any) -> float:
    """The largest finite value (NaN when there is none)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return max(finite) if finite else math.nan


def execute_point(function: PointFunction | str | None, task: Mapping[str, Any], key: str) -> dict[str, Any]:
    """Run ``function(task)`` (in any worker) and return its record; an exception -> status 'failed'."""
    from ssmpc.io import to_jsonable
    from ssmpc.threads import limit_blas_threads

    limit_blas_threads(1)
    started = time.perf_counter()
    record: dict[str, Any] = {
        "id": task["id"],
        "key": key,
        "index": task["index"],
        "seed": task["seed"],
        "values": dict(task["values"]),
    }
    try:
        fn, _ = resolve_function(function)
        result = fn(task)
        record.update(status="ok", error=None, result=result)
    except Exception as error:  # a failing point is recorded, the sweep goes on
        record.update(
            status="failed",
            error=f"{type(error).__name__}: {error}",
            traceback=traceback.format_exc(limit=8),
            result=None,
        )
    record["wall_time_s"] = time.perf_counter() - started
    record["host"] = platform.node()
    return to_jsonable(record)
