"""Run a sweep on an executor, resumably, and write the results table and plots.

Layout of ``DIR``:

* ``spec.json``: the resolved spec;
* ``points/<id>.json``: one record per finished point (``status`` 'ok' or 'failed', its error,
  the parameter values, the per-controller figures, wall time, host), written atomically by
  the main process as results arrive. A rerun skips points whose record is 'ok' with the same
  key (a hash of the task, the point function and the package's code); failed points are run
  again. With ``keep_finished`` (``--keep-finished``) a finished point of the same task, point
  function and shared fitting defaults is kept although the code changed since (each record has
  the ``code`` fingerprint it ran with; ``run.stale`` lists the points kept that way).
* ``sweep.csv`` and ``sweep.json`` (``sweep.parquet`` too when pyarrow is installed): one row per
  point with the parameters beside the figures (:func:`results_table`: per controller the mean and
  p95 error and ``saturated_fraction``, the share of steps with a cable at a bound it does not rest
  at); ``sweep.json`` adds the
  population summary per controller and run statistics;
* ``plots/error_vs_<parameter>.png``: mean tracking error against each varied parameter.

Executors: ``local`` (a :class:`~concurrent.futures.ProcessPoolExecutor` with the ``spawn``
start method) and ``dask`` (``dask.distributed``: ``Client(scheduler)`` or an in-process
``LocalCluster``; retries, progress and worker failures are Dask's). Every task carries its own
seeds, so the table does not depend on the executor, the number of workers or the order.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ssmpc.sweep.points import PointFunction, execute_point, plan_points, resolve_function
from ssmpc.sweep.spec import SweepSpec

__all__ = [
    "ABOVE_MM",
    "EXECUTORS",
    "WITHIN_FACTOR",
    "population_summary",
    "results_table",
    "run_sweep",
    "table_csv",
]

EXECUTORS = ("local", "dask")
#: Per-controller columns of the table (then ``<controller>.<reference>.mean_error_mm``).
FIGURES = ("mean_error_mm", "p95_error_mm", "saturated_fraction")


def _read_record(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _task_identity(task: Mapping[str, Any], function: str) -> dict[str, Any]:
    """What a point's result depends on besides the code: the task, the point function, the shared
    fitting defaults (:func:`~ssmpc.models.defaults.fitting_protocol`) and the tuning's base settings."""
    from ssmpc.closed_loop.tuning import TUNING_BASE
    from ssmpc.models.defaults import fitting_protocol

    return {
        "task": task,
        "function": function,
        "fitting": fitting_protocol(),
        "tuning_base": TUNING_BASE.to_dict(),
    }


def _same_task(record: Mapping[str, Any], task: Mapping[str, Any], function: str) -> bool:
    """Whether a finished point's record is of ``task`` run by ``function`` with the current fitting
    defaults, whatever the code (never for records written before the identity held those defaults,
    2026-12-23, or without a task key)."""
    from ssmpc.results.reproduce import task_key

    return "task_key" in record and bool(
        record["task_key"] == task_key(_task_identity(task, function), code=False)
    )


def _columns(spec: SweepSpec) -> list[str]:
    columns = ["point", "index", "seed", "status", "error"]
    columns += [p.path for p in spec.parameters]
    for controller in spec.controllers:
        columns += [f"{controller}.{figure}" for figure in FIGURES]
        if len(spec.references) > 1:
            columns += [f"{controller}.{ref}.mean_error_mm" for ref in spec.references]
    return columns


def results_table(
    spec: SweepSpec, records: Sequence[Mapping[str, Any]]
) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows (one per point, in plan order); figures are NaN for failed points."""
    columns = _columns(spec)
    rows = []
    for record in records:
        row: dict[str, Any] = {
            "point": record["id"],
            "index": record["index"],
            "seed": record["seed"],
            "status": record["status"],
            "error": record.get("error") or "",
        }
        row.update({p.path: record["values"].get(p.path) for p in spec.parameters})
        result = (record.get("result") or {}).get("controllers", {})
        for controller in spec.controllers:
            entry = result.get(controller, {})
            for figure in FIGURES:
                value = entry.get(figure)
                row[f"{controller}.{figure}"] = math.nan if value is None else float(value)
            if len(spec.references) > 1:
                for ref in spec.references:
                    value = entry.get("references", {}).get(ref, {}).get("mean_error_mm")
                    row[f"{controller}.{ref}.mean_error_mm"] = math.nan if value is None else float(value)
        rows.append(row)
    return columns, rows


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def table_csv(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """The table as CSV text (floats as ``repr``: exact; NaN/None as empty cells)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buffer.getvalue()


#: A controller is "within reach" at a point when its error is at most this multiple of the best one's.
WITHIN_FACTOR = 1.5
#: The error (mm) above which a point counts as a failure in the summary's ``above_mm`` count.
ABOVE_MM = 0.5


def population_summary(
    spec: SweepSpec,
    rows: Sequence[Mapping[str, Any]],
    within: float = WITHIN_FACTOR,
    above_mm: float = ABOVE_MM,
) -> dict[str, dict[str, Any]]:
    """Per controller over the finished points: median, mean, worst (max), p90 of the mean error;
    and against the other controllers at the points where all of them finished: the number of
    points where it is the best (``best_at``), where it is within ``within`` x the best
    (``within_best``, with ``compared`` points) and where it is above ``above_mm``."""
    import numpy as np

    columns = {c: f"{c}.mean_error_mm" for c in spec.controllers}
    complete = [r for r in rows if all(math.isfinite(float(r[col])) for col in columns.values())]
    best = [min(float(r[col]) for col in columns.values()) for r in complete]
    out = {}
    for controller, column in columns.items():
        finished = [(float(r[column]), r["point"]) for r in rows if math.isfinite(r[column])]
        values = np.array([v for v, _ in finished])
        mine = [float(r[column]) for r in complete]
        out[controller] = {
            "points": len(finished),
            "median_mm": float(np.median(values)) if finished else None,
            "mean_mm": float(np.mean(values)) if finished else None,
            "p90_mm": float(np.percentile(values, 90)) if finished else None,
            "worst_mm": max(finished)[0] if finished else None,
            "worst_point": max(finished)[1] if finished else None,
            "best_mm": min(finished)[0] if finished else None,
            "compared": len(complete),
            "best_at": sum(v == b for v, b in zip(mine, best, strict=True)),
            "within_best": sum(v <= within * b for v, b in zip(mine, best, strict=True)),
            "within_factor": float(within),
            "above_mm": sum(v > above_mm for v, _ in finished),
            "above_threshold_mm": float(above_mm),
        }
    return out


# --------------------------------------------------------------------------- executors
def _failed(task: Mapping[str, Any], key: str, error: BaseException) -> dict[str, Any]:
    """The record of a point whose worker failed (after the executor's retries)."""
    return {
        "id": task["id"],
        "key": key,
        "index": task["index"],
        "seed": task["seed"],
        "values": dict(task["values"]),
        "status": "failed",
        "error": f"{type(error).__name__}: {error}",
        "result": None,
        "wall_time_s": None,
        "host": None,
    }


def _run_local(
    todo: Sequence[tuple[dict[str, Any], str]],
    function: Any,
    jobs: int,
    finish: Callable[[dict[str, Any]], None],
) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = {pool.submit(execute_point, function, task, key): (task, key) for task, key in todo}
        for future in as_completed(futures):
            task, key = futures[future]
            try:
                finish(future.result())
            except Exception as error:  # the worker process died (BrokenProcessPool ...)
                finish(_failed(task, key, error))


def _run_dask(
    todo: Sequence[tuple[dict[str, Any], str]],
    function: Any,
    jobs: int,
    finish: Callable[[dict[str, Any]], None],
    scheduler: str | None,
    client: Any,
    retries: int,
) -> dict[str, Any]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as error:  # pragma: no cover - dask is a declared dependency
        raise ValueError("--executor dask needs dask.distributed: pip install 'dask[distributed]'") from error

    info: dict[str, Any] = {}
    cluster = None
    own_client = client is None
    if client is None:
        if scheduler is not None:
            client = Client(scheduler)
        else:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            cluster = LocalCluster(
                n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
            client = Client(cluster)
    try:
        info["scheduler"] = client.scheduler.address
        info["workers"] = len(client.scheduler_info().get("workers", {}))
        futures = {}
        for task, key in todo:
            future = client.submit(
                execute_point,
                function,
                task,
                key,
                key=f"ssmpc-sweep-{task['id']}-{key}",
                retries=retries,
                pure=False,
            )
            futures[future] = (task, key)
        for future in as_completed(futures):
            task, key = futures[future]
            try:
                finish(future.result())
            except Exception as error:  # KilledWorker, lost worker after the retries, ...
                finish(_failed(task, key, error))
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
    return info


# --------------------------------------------------------------------------- the sweep
def run_sweep(
    spec: SweepSpec,
    out_dir: str | os.PathLike[str],
    executor: str = "local",
    jobs: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    retries: int = 1,
    point_function: PointFunction | str | None = None,
    max_points: int | None = None,
    progress: bool = True,
    plots: bool = True,
    keep_finished: bool = False,
) -> dict[str, Any]:
    """Run (or resume) the sweep into ``out_dir``; returns what ``sweep.json`` holds plus file paths.

    ``client`` (an existing ``distributed.Client``) overrides ``scheduler`` for the dask executor;
    ``point_function`` (a callable or ``'module:function'``) replaces :func:`run_point` (tests);
    ``max_points`` runs only the first N points of the plan; ``keep_finished`` keeps finished
    points of the same task and fitting defaults although the code changed (records written
    before their task keys held the fitting defaults, 2026-12-23, are rerun).
    """
    from ssmpc.io import write_json
    from ssmpc.results.reproduce import code_fingerprint, task_key

    if not isinstance(spec, SweepSpec):
        raise TypeError(f"`spec` must be a SweepSpec; received {type(spec).__name__}")
    if executor not in EXECUTORS:
        raise ValueError(f"`executor` must be one of {list(EXECUTORS)}; received {executor!r}")
    if jobs is None:
        jobs = max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"`jobs` must be an integer >= 1; received {jobs!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"`retries` must be an integer >= 0; received {retries!r}")
    if (scheduler is not None or client is not None) and executor != "dask":
        raise ValueError(f"`scheduler` needs executor 'dask'; received executor {executor!r}")
    if not isinstance(keep_finished, bool):
        raise ValueError(f"`keep_finished` must be True or False; received {keep_finished!r}")
    if max_points is not None and (
        isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1
    ):
        raise ValueError(f"`max_points` must be an integer >= 1; received {max_points!r}")
    function, function_name = resolve_function(point_function)
    shipped = point_function if isinstance(point_function, str) else function
    if point_function is None:
        shipped = function_name  # by name: nothing to pickle but a string

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"`out_dir` must be a directory; received {os.fspath(out_dir)!r}, an existing file")
    (out / "points").mkdir(parents=True, exist_ok=True)
    write_json(out / "spec.json", spec.to_dict())
    started = time.perf_counter()
    tasks = plan_points(spec)
    if max_points is not None:
        tasks = tasks[:max_points]
    keyed = [(task, task_key(_task_identity(task, function_name))) for task in tasks]
    code = code_fingerprint()
    tasks_by_id = {task["id"]: task for task in tasks}
    records: dict[str, dict[str, Any]] = {}
    skipped: list[str] = []
    stale: list[str] = []
    for task, key in keyed:
        record = _read_record(out / "points" / f"{task['id']}.json")
        if record is None or record.get("status") != "ok":
            continue
        if record.get("key") == key:
            records[task["id"]] = record
            skipped.append(task["id"])
        elif keep_finished and _same_task(record, task, function_name):
            records[task["id"]] = record
            skipped.append(task["id"])
            stale.append(task["id"])
    todo = [(task, key) for task, key in keyed if task["id"] not in records]

    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(
            total=len(keyed),
            initial=len(keyed) - len(todo),
            desc="sweep",
            unit="point",
            file=sys.stderr,
            dynamic_ncols=True,
        )
    ran: list[str] = []

    def finish(record: dict[str, Any]) -> None:
        identity = _task_identity(tasks_by_id[record["id"]], function_name)
        record = record | {"task_key": task_key(identity, code=False), "code": code}
        write_json(out / "points" / f"{record['id']}.json", record)
        records[record["id"]] = record
        ran.append(record["id"])
        if bar is not None:
            bar.set_postfix_str(f"{record['id']} {record['status']}", refresh=False)
            bar.update(1)

    info: dict[str, Any] = {}
    try:
        if todo:
            if executor == "local":
                _run_local(todo, shipped, jobs, finish)
            else:
                info = _run_dask(todo, shipped, jobs, finish, scheduler, client, retries)
    finally:
        if bar is not None:
            bar.close()

    ordered = [records[task["id"]] for task, _ in keyed]
    columns, rows = results_table(spec, ordered)
    files = {"csv": str(out / "sweep.csv"), "json": str(out / "sweep.json"), "parquet": None}
    from ssmpc.datasets import atomic_path

    with atomic_path(out / "sweep.csv") as tmp:
        tmp.write_text(table_csv(columns, rows), encoding="utf-8")
    try:
        import pyarrow
        import pyarrow.parquet

        with atomic_path(out / "sweep.parquet") as tmp:
            pyarrow.parquet.write_table(pyarrow.Table.from_pylist(rows), str(tmp))
        files["parquet"] = str(out / "sweep.parquet")
    except ImportError:
        pass
    if plots:
        from ssmpc.sweep.plots import write_plots

        files["plots"] = [str(p) for p in write_plots(spec, rows, out / "plots")]
    failed = [r["point"] for r in rows if r["status"] != "ok"]
    times = [records[t["id"]].get("wall_time_s") for t, _ in keyed if t["id"] in ran]
    times = [t for t in times if t is not None]
    results = {
        "spec": spec.to_dict(),
        "columns": columns,
        "rows": rows,
        "summary": population_summary(spec, rows),
        "failed": {r["point"]: r["error"] for r in rows if r["status"] != "ok"},
        "run": {
            "executor": executor,
            "jobs": jobs,
            **info,
            "points": len(rows),
            "ran": ran,
            "skipped": skipped,
            "stale": stale,
            "failed": failed,
            "point_time_s_median": float(sorted(times)[len(times) // 2]) if times else None,
            "point_time_s_total": float(sum(times)),
            "wall_time_s": time.perf_counter() - started,
        },
        "files": files,
    }
    write_json(out / "sweep.json", results)
    return results
