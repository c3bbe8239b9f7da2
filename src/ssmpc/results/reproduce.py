"""``ssmpc reproduce``: the paper end to end on the simulated testbed, with a resumable cache.

Tasks (each with its own seeds, so results do not depend on ``jobs`` or on the order they run):

1. ``collect`` per design: the Step 1 / Step 3 datasets (:func:`ssmpc.testbed.protocols.collect_all`)
   in ``DIR/data/<design>/`` and held-out forced runs of another seed (``heldout.h5``) for the
   open-loop prediction comparison.
2. ``control`` per design x controller: :func:`ssmpc.results.comparison.compare_controllers` for
   that controller (fit, tune, track the evaluation references; the model and the tracking logs
   kept in ``DIR/artifacts/<design>/``), then the laser-spot task with the tuned settings
   (:func:`ssmpc.results.spot.run_laser_spot`).
3. ``prediction`` per design (in the main process, once the design's models exist): open-loop
   prediction of the held-out runs by the three models from identical initial samples and inputs.

Every finished task writes ``DIR/cache/<task>-<key>.json`` atomically; ``key`` hashes the task's
resolved configuration (and the keys of the tasks it depends on), so a rerun skips finished tasks
and a changed configuration recomputes. :func:`run_reproduce` then assembles ``DIR/results.json``
(see :mod:`ssmpc.results.schema`); the held-out prediction series the report plots are written with
it (``cache/prediction-<design>-<key>.h5``), so the report loads no model.

Slightly over 600 lines: the configuration, the task plan, the task bodies and the parallel runner
are one resumable job and share its cache-key rules; the assembly is in :mod:`.assemble`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.closed_loop.tuning import DEFAULT_GRID, TUNING_DURATION_S
from ssmpc.io import write_json
from ssmpc.results.comparison import (
    ABLATION_VARIANTS,
    CONTROLLERS,
    MODEL_CONFIGS,
    controller_input_path,
    controller_kind,
    controller_path_options,
)
from ssmpc.results.schema import SCHEMA_VERSION
from ssmpc.threads import limit_blas_threads

__all__ = [
    "DEFAULT_DESIGNS",
    "ReproduceConfig",
    "Task",
    "design_label",
    "plan_tasks",
    "run_reproduce",
    "software_versions",
    "task_key",
]

#: The shipped designs, the paper's default first.
DEFAULT_DESIGNS = ("diamond_70A", "rectangular_70A", "diamond_90A")
#: Seed offsets of the independent random streams of one design.
HELDOUT_SEED_OFFSET = 1000
SPOT_SEED_OFFSET = 2000


def _strings(name: str, value: Any, allowed: Sequence[str] | None = None) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) == 0:
        raise ValueError(f"`{name}` must be a non-empty list of names; received {value!r}")
    items = tuple(value)
    for item in items:
        if not isinstance(item, str) or not item:
            raise ValueError(f"`{name}` must hold non-empty strings; received {item!r}")
        if allowed is not None and item not in allowed:
            raise ValueError(f"`{name}` must be some of {list(allowed)}; received {item!r}")
    if len(set(items)) != len(items):
        raise ValueError(f"`{name}` must not repeat a name; received {list(items)}")
    return items


def _seconds(name: str, value: Any, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"`{name}` must be a positive number of seconds; received {value!r}")
    return float(value)


def _model_settings(value: Any) -> dict[str, dict[str, Any]]:
    """Validated ``model_settings``: model kinds to hyper-parameters their class accepts."""
    from ssmpc.models.io import model_class

    if not isinstance(value, Mapping):
        raise ValueError(f"`model_settings` must map model kinds to settings; received {value!r}")
    out = {}
    kinds = sorted(set(CONTROLLERS.values()))
    for kind, settings in value.items():
        if kind not in kinds:
            raise ValueError(f"`model_settings` kinds must be some of {kinds}; received {kind!r}")
        if not isinstance(settings, Mapping):
            raise ValueError(f"`model_settings[{kind!r}]` must map names to values; received {settings!r}")
        known = model_class(kind)().get_config()
        unknown = sorted(set(settings) - set(known))
        if unknown:
            from ssmpc.models.ssm.files import REMOVED_HYPER_PARAMETERS

            moved = sorted(set(unknown) & set(REMOVED_HYPER_PARAMETERS)) if kind == "ssm" else []
            hint = (
                f" ({moved} are options of the shared input path now, chosen for SSM-MPC by its "
                "held-out prediction)"
                if moved
                else ""
            )
            raise ValueError(
                f"`model_settings[{kind!r}]`: unknown hyper-parameter(s) {unknown}; expected some of "
                f"{sorted(known)}{hint}"
            )
        config = dict(MODEL_CONFIGS[kind]) | dict(settings)
        try:
            model = model_class(kind)(**config)
            validate = getattr(model, "_validate_config", None)
            if validate is not None:
                validate()
        except (TypeError, ValueError) as error:
            raise ValueError(f"`model_settings[{kind!r}]`: {error}") from error
        out[str(kind)] = dict(settings)
    return out


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """What ``ssmpc reproduce`` runs (validated; ``to_dict``/``from_dict``; ``quick()`` for CI).

    designs : built-in design names (or design TOML paths).
    references : evaluation references (names of :data:`ssmpc.testbed.REFERENCE_NAMES`).
    controllers : some of :data:`ssmpc.results.comparison.CONTROLLERS`.
    seed : base seed; every task derives its own seeds from it.
    ablation : also run :data:`ssmpc.results.comparison.ABLATION_VARIANTS` (the paper-plain SSM,
        and it, LK and CC with the shared input path: lag only, and with its |u| features and
        creep filters as SSM-MPC has them), reported in ``results["ablation"]`` beside the
        default controllers.
    seeds : how many seeds to run (``seed .. seed + seeds - 1``; data, plant and tracker noise all
        change). The tables are the base seed's; ``results["seeds"]`` adds every figure's mean and
        95 % interval over the seeds and the paired controller differences
        (:mod:`ssmpc.results.seeds`).
    protocol_quick : use the CI-sized data protocols (:meth:`ProtocolConfig.quick`).
    decay_release : how the decays are released (``"hand"``, like the real rig, or ``"cables"``).
    duration_s : closed-loop duration per reference (None: three periods).
    tuning_duration_s, grid : the shared tuning procedure's run length and grid.
    spot_duration_s : length of the laser-spot run.
    heldout_runs : forced runs (another seed) held out for the open-loop prediction comparison.
    model_settings : per model kind, hyper-parameters that replace or add to those of
        :data:`ssmpc.results.comparison.MODEL_CONFIGS` (e.g. ``{"ssm": {"linear_refit": "cv"}}``).
    """

    designs: tuple[str, ...] = DEFAULT_DESIGNS
    references: tuple[str, ...] = (
        "circle_2s",
        "circle_4s",
        "circle_8s",
        "figure8_2s",
        "figure8_4s",
        "figure8_8s",
    )
    controllers: tuple[str, ...] = tuple(CONTROLLERS)
    seed: int = 0
    seeds: int = 1
    ablation: bool = False
    protocol_quick: bool = False
    decay_release: str = "hand"
    duration_s: float | None = None
    tuning_duration_s: float = TUNING_DURATION_S
    grid: Mapping[str, tuple[Any, ...]] = dataclasses.field(
        default_factory=lambda: {k: tuple(v) for k, v in DEFAULT_GRID.items()}
    )
    spot_duration_s: float = 12.0
    heldout_runs: int = 2
    model_settings: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        from ssmpc.testbed import REFERENCE_NAMES

        object.__setattr__(self, "designs", _strings("designs", self.designs))
        object.__setattr__(self, "references", _strings("references", self.references, REFERENCE_NAMES))
        object.__setattr__(self, "controllers", _strings("controllers", self.controllers, tuple(CONTROLLERS)))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"`seed` must be an integer >= 0; received {self.seed!r}")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValueError(f"`seeds` must be an integer >= 1; received {self.seeds!r}")
        if not isinstance(self.ablation, bool):
            raise ValueError(f"`ablation` must be true or false; received {self.ablation!r}")
        if not isinstance(self.protocol_quick, bool):
            raise ValueError(f"`protocol_quick` must be true or false; received {self.protocol_quick!r}")
        from ssmpc.testbed.protocols import DECAY_RELEASES

        if self.decay_release not in DECAY_RELEASES:
            raise ValueError(
                f"`decay_release` must be one of {list(DECAY_RELEASES)}; received {self.decay_release!r}"
            )
        object.__setattr__(self, "duration_s", _seconds("duration_s", self.duration_s, allow_none=True))
        object.__setattr__(self, "tuning_duration_s", _seconds("tuning_duration_s", self.tuning_duration_s))
        object.__setattr__(self, "spot_duration_s", _seconds("spot_duration_s", self.spot_duration_s))
        if self.spot_duration_s <= 2.0:
            raise ValueError(f"`spot_duration_s` must be > 2 s; received {self.spot_duration_s!r}")
        if not isinstance(self.grid, Mapping) or not self.grid:
            raise ValueError(f"`grid` must map setting names to lists of values; received {self.grid!r}")
        from ssmpc.closed_loop.tuning import settings_grid

        def values(v: Any) -> tuple[Any, ...]:  # JSON gives lists: tuples all the way down
            items = v if isinstance(v, list | tuple) else (v,)
            return tuple(tuple(x) if isinstance(x, list | tuple) else x for x in items)

        grid = {str(k): values(v) for k, v in self.grid.items()}
        settings_grid(grid)  # validates the names and values
        object.__setattr__(self, "grid", grid)
        if (
            isinstance(self.heldout_runs, bool)
            or not isinstance(self.heldout_runs, int)
            or self.heldout_runs < 1
        ):
            raise ValueError(f"`heldout_runs` must be an integer >= 1; received {self.heldout_runs!r}")
        object.__setattr__(self, "model_settings", _model_settings(self.model_settings))

    @classmethod
    def quick(cls, **changes: Any) -> ReproduceConfig:
        """The CI run: one design, one reference, short runs, a two-point tuning grid."""
        values: dict[str, Any] = {
            "designs": ("diamond_70A",),
            "references": ("circle_2s",),
            "protocol_quick": True,
            "duration_s": 5.0,
            "tuning_duration_s": 3.0,
            "grid": {"horizon": (10,), "r_weight": (0.3, 1.0)},
            "spot_duration_s": 5.0,
            "heldout_runs": 1,
        }
        return cls(**(values | changes))

    def model_config(self, kind: str) -> dict[str, Any]:
        """The hyper-parameters of model ``kind`` in this run (the shared ones and the changes)."""
        return dict(MODEL_CONFIGS[kind]) | dict(self.model_settings.get(kind, {}))

    def controller_config(self, controller: str) -> dict[str, Any]:
        """The hyper-parameters of a controller's model: its kind's, and an ablation variant's changes."""
        config = self.model_config(controller_kind(controller))
        if controller in ABLATION_VARIANTS:
            config |= ABLATION_VARIANTS[controller].changes
        return config

    @property
    def all_controllers(self) -> tuple[str, ...]:
        """The controllers this run runs: the chosen ones, then the ablation's variants if asked."""
        return self.controllers + (tuple(ABLATION_VARIANTS) if self.ablation else ())

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)
        values["grid"] = {k: list(v) for k, v in self.grid.items()}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ReproduceConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown reproduce setting(s) {unknown}; expected some of {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclasses.dataclass(frozen=True)
class Task:
    """One cacheable unit of work: ``kind`` ('collect' or 'control'), its parameters and key."""

    kind: str
    design: str
    controller: str | None
    params: Mapping[str, Any]
    key: str
    depends: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        label = self.design if self.controller is None else f"{self.design}__{self.controller}"
        return f"{self.kind}-{label}".replace("/", "_").replace(os.sep, "_")

    def cache_path(self, out_dir: str | os.PathLike[str]) -> Path:
        return Path(out_dir) / "cache" / f"{self.name}-{self.key}.json"


@functools.cache
def code_fingerprint() -> str:
    """SHA-256 of the installed package's source and design files: a code change invalidates the
    cache even when the version number stays the same (an editable install under development)."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".toml") and p.is_file()):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def task_key(params: Mapping[str, Any], code: bool = True) -> str:
    """Short hash of a task's resolved parameters (JSON, sorted keys), the package version and
    :func:`code_fingerprint` (``code=False``: the parameters alone, the same across code changes)."""
    from ssmpc import __version__

    identity: dict[str, Any] = {"params": params}
    if code:
        identity |= {"ssmpc": __version__, "code": code_fingerprint()}
    text = json.dumps(identity, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def design_label(design: str) -> str:
    """The label of a design: its name, or a TOML file's stem."""
    return Path(design).stem if design.endswith(".toml") else design


def seed_label(design: str, seed: int, base_seed: int) -> str:
    """The folder and task label of ``design`` at ``seed``: the plain label for the base seed."""
    label = design_label(design)
    return label if seed == base_seed else f"{label}__seed{seed}"


def plan_tasks(config: ReproduceConfig) -> list[Task]:
    """The collect and control tasks of ``config`` (collect tasks first), for every seed."""
    tasks = []
    for seed in range(config.seed, config.seed + config.seeds):
        for design in config.designs:
            label = seed_label(design, seed, config.seed)
            collect = {
                "design": design,
                "seed": seed,
                "protocol_quick": config.protocol_quick,
                "decay_release": config.decay_release,
                "heldout_runs": config.heldout_runs,
                "heldout_seed": seed + HELDOUT_SEED_OFFSET,
            }
            if seed != config.seed:  # the base seed's keys (and cache) stay those of a one-seed run
                collect["label"] = label
            ckey = task_key({"kind": "collect", **collect})
            tasks.append(Task("collect", label, None, collect, ckey))
            for controller in config.all_controllers:
                control = {
                    "design": design,
                    "controller": controller,
                    "model_config": config.controller_config(controller),
                    "references": list(config.references),
                    "seed": seed,
                    "duration_s": config.duration_s,
                    "tuning_duration_s": config.tuning_duration_s,
                    "grid": {k: list(v) for k, v in config.grid.items()},
                    "spot_duration_s": config.spot_duration_s,
                    "spot_seed": seed + SPOT_SEED_OFFSET,
                    "data_key": ckey,
                }
                # only a shared path is recorded: the own-path tasks keep the keys they had
                if controller_input_path(controller) != "own":
                    control["input_path"] = controller_input_path(controller)
                if controller_path_options(controller):  # and the lag-only path's theirs
                    control["path_options"] = controller_path_options(controller)
                if seed != config.seed:
                    control["label"] = label
                tasks.append(
                    Task(
                        "control",
                        label,
                        controller,
                        control,
                        task_key({"kind": "control", **control}),
                        depends=(ckey,),
                    )
                )
    return tasks


# --------------------------------------------------------------------------- task bodies
def _run_collect(params: Mapping[str, Any], out_dir: str) -> dict[str, Any]:
    from ssmpc.datasets import write_trajectories
    from ssmpc.testbed.protocols import ProtocolConfig, collect_all, collect_forced

    folder = Path(out_dir) / "data" / params.get("label", design_label(params["design"]))
    summary = collect_all(
        params["design"],
        folder,
        seed=params["seed"],
        quick=params["protocol_quick"],
        progress=False,
        decay_release=params.get("decay_release", "hand"),
    )
    base = ProtocolConfig.quick() if params["protocol_quick"] else ProtocolConfig()
    held = dataclasses.replace(base, n_forced=int(params["heldout_runs"]))
    runs = collect_forced(params["design"], params["heldout_seed"], held, progress=False)
    path = write_trajectories(
        folder / "heldout.h5", runs, {"kind": "heldout", "seed": params["heldout_seed"]}
    )
    summary["files"]["heldout"] = str(path)
    summary["counts"]["heldout"] = len(runs)
    return summary


def _run_control(params: Mapping[str, Any], out_dir: str) -> dict[str, Any]:
    from ssmpc.closed_loop import TrackingSettings
    from ssmpc.models import load_model
    from ssmpc.results.comparison import compare_controllers
    from ssmpc.results.spot import run_spot_task

    design = params["design"]
    label = params.get("label", design_label(design))
    controller = params["controller"]
    out = compare_controllers(
        design,
        Path(out_dir) / "data" / label,
        params["references"],
        seed=params["seed"],
        duration=params["duration_s"],
        tuning_duration=params["tuning_duration_s"],
        grid={k: tuple(v) for k, v in params["grid"].items()},
        controllers=(controller,),
        progress=False,
        artifacts_dir=Path(out_dir) / "artifacts" / label,
        model_configs={controller_kind(controller): params["model_config"]},
    )
    entry = out["controllers"][controller]
    model = load_model(entry["files"]["model"])
    started = time.perf_counter()
    # the spot task: cost="spot", tuned by the shared procedure (the run's grid with the spot cost)
    # on its own tuning motion
    task = run_spot_task(
        design,
        model,
        params["spot_duration_s"],
        seed=params["spot_seed"],
        tuning_duration=params["tuning_duration_s"],
        grid={k: tuple(v) for k, v in params["grid"].items()} | {"cost": ("spot",)},
    )
    spot = dict(task.pop("known"))  # the known-motion figures at the top level
    spot["predicted"] = task.pop("predicted")
    spot |= {"settings": task["settings"], "tuning": task["tuning"], "run_s": time.perf_counter() - started}
    TrackingSettings.from_dict(spot["settings"])  # validated
    for mode, figures in (("known", spot), ("predicted", spot["predicted"])):
        series_file = Path(out_dir) / "artifacts" / label / f"{controller}_laser_spot_{mode}.json"
        write_json(series_file, figures.pop("series"))
        figures["series_file"] = str(series_file)
    entry["laser_spot"] = spot
    entry["design"] = out["design"]
    return entry


_RUNNERS: dict[str, Callable[[Mapping[str, Any], str], dict[str, Any]]] = {
    "collect": _run_collect,
    "control": _run_control,
}


def execute_task(
    kind: str, params: Mapping[str, Any], key: str, out_dir: str, cache_file: str
) -> dict[str, Any]:
    """Run one task and write its JSON atomically to ``cache_file`` (also in a worker process)."""
    from ssmpc.io import to_jsonable

    limit_blas_threads(1)  # one BLAS thread per task: results do not depend on the machine's load
    started = time.perf_counter()
    result = _RUNNERS[kind](params, out_dir)
    record = {
        "key": key,
        "kind": kind,
        "params": dict(params),
        "result": result,
        "wall_time_s": time.perf_counter() - started,
    }
    record = to_jsonable(record)
    write_json(cache_file, record)
    return record


def _read_cached(task: Task, out_dir: Path) -> dict[str, Any] | None:
    path = task.cache_path(out_dir)
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return record if record.get("key") == task.key else None


def software_versions() -> dict[str, str]:
    """Versions of python, numpy, scipy, mujoco and ssmpc (and the platform)."""
    import mujoco
    import scipy

    from ssmpc import __version__

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "mujoco": mujoco.__version__,
        "ssmpc": __version__,
        "platform": platform.platform(),
    }


# --------------------------------------------------------------------------- scheduling
def run_tasks(
    tasks: Sequence[Task], out_dir: Path, jobs: int = 1, progress: bool = True
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Run the tasks not yet cached (dependencies first); returns ``{name: record}`` and run stats."""
    records: dict[str, dict[str, Any]] = {}
    skipped, ran = [], []
    for task in tasks:
        cached = _read_cached(task, out_dir)
        if cached is not None:
            records[task.name] = cached
            skipped.append(task.name)
    todo = [t for t in tasks if t.name not in records]
    done_keys = {t.key for t in tasks if t.name in records}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(tasks),
            initial=len(tasks) - len(todo),
            desc="reproduce",
            unit="task",
            file=sys.stderr,
            dynamic_ncols=True,
        )

    def finish(task: Task, record: dict[str, Any]) -> None:
        records[task.name] = record
        done_keys.add(task.key)
        ran.append(task.name)
        if bar is not None:
            bar.set_postfix_str(task.name, refresh=False)
            bar.update(1)

    args = {t.name: (t.kind, dict(t.params), t.key, str(out_dir), str(t.cache_path(out_dir))) for t in todo}
    try:
        if jobs <= 1:
            for task in todo:  # `tasks` lists dependencies first
                finish(task, execute_task(*args[task.name]))
        else:
            import multiprocessing

            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            context = multiprocessing.get_context("spawn")
            pending = list(todo)
            running: dict[Future, Task] = {}
            with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
                while pending or running:
                    ready = [t for t in pending if all(d in done_keys for d in t.depends)]
                    # data first: a collect task unblocks three control tasks
                    for task in sorted(ready, key=lambda t: t.kind != "collect"):
                        if len(running) >= jobs:
                            break
                        running[pool.submit(execute_task, *args[task.name])] = task
                        pending.remove(task)
                    if not running:
                        missing = sorted({d for t in pending for d in t.depends} - done_keys)
                        raise RuntimeError(f"tasks wait for dependencies that never ran: {missing}")
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in finished:
                        finish(running.pop(future), future.result())
    finally:
        if bar is not None:
            bar.close()
    return records, {"skipped": skipped, "ran": ran}


def run_reproduce(
    config: ReproduceConfig,
    out_dir: str | os.PathLike[str],
    jobs: int = 1,
    progress: bool = True,
    report: bool = True,
) -> dict[str, Any]:
    """Run (or resume) everything and write ``DIR/results.json`` (and the report); returns the results."""
    from ssmpc.results.assemble import assemble_results

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"`jobs` must be an integer >= 1; received {jobs!r}")
    from ssmpc.testbed import resolve_design

    for design in config.designs:
        resolve_design(design)  # a clear error before any work
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    tasks = plan_tasks(config)
    records, stats = run_tasks(tasks, out, jobs=jobs, progress=progress)
    base = [t for t in tasks if t.params["seed"] == config.seed]
    results = assemble_results(config, base, records, out)
    if config.seeds > 1:
        from ssmpc.results.seeds import seed_summary

        per_seed: dict[int, dict[str, dict[str, Any]]] = {}
        for task in tasks:
            if task.kind == "control":
                design = design_label(task.params["design"])
                per_seed.setdefault(task.params["seed"], {}).setdefault(design, {})
                per_seed[task.params["seed"]][design][task.controller] = records[task.name]["result"]
        results["seeds"] = seed_summary(per_seed)
    results["run"] = {
        "jobs": jobs,
        "tasks_skipped": stats["skipped"],
        "tasks_ran": stats["ran"],
        "task_time_s": {t.name: records[t.name]["wall_time_s"] for t in tasks},
    }
    results["wall_time_s"] = time.perf_counter() - started  # the report states the time up to here
    if report:
        from ssmpc.report import write_report
        from ssmpc.report.records import ReproduceResults

        written = write_report(ReproduceResults.from_dict(results), out)  # it renders what it is given
        results["report"] = {k: str(v) for k, v in written.items()}
    results["wall_time_s"] = time.perf_counter() - started
    write_json(out / "results.json", results)
    return results


__all__ += ["execute_task", "run_tasks", "SCHEMA_VERSION"]
