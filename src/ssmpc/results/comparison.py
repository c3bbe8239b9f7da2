"""SSM-MPC vs LK-MPC vs CC-MPC on one design: same data, same fitting, same tuning, same references.

1. Data: the paper's Step 1 and Step 3 datasets of the design (``ssmpc collect``).
2. Models: each kind fitted by :func:`ssmpc.models.delay.fit_model` (input dead time chosen by
   held-out forced-run prediction, the same procedure for all) with the configuration in
   :data:`MODEL_CONFIGS` and the kind's default input path
   (:data:`ssmpc.models.defaults.INPUT_PATH_DEFAULTS`: the SSM behind the full shared path, Koopman
   and CC their own); the ablation's variants with the input path each names.
3. Tuning: :func:`ssmpc.closed_loop.tune_controller` on the tuning reference (a 3 s circle that
   is not evaluated), same grid, duration and seed for every controller.
4. Evaluation: closed-loop tracking of every evaluation reference; the mean / p95 true-tip error
   after the first period, the error the tracker measures, solve times.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

from ssmpc.closed_loop import track, tune_controller, tuning_reference
from ssmpc.closed_loop.tuning import (
    DEFAULT_GRID,
    PLANT_SEED_OFFSET,
    TUNING_AMPLITUDE,
    TUNING_BASE,
    TUNING_DURATION_S,
)
from ssmpc.datasets import Trajectory, read_trajectories
from ssmpc.models.defaults import FIT_DEFAULTS, FULL_PATH, default_input_path
from ssmpc.models.delay import fit_model

__all__ = [
    "ABLATION_VARIANTS",
    "CONTROLLERS",
    "MODEL_CONFIGS",
    "FULL_PATH",
    "AblationVariant",
    "compare_controllers",
    "controller_input_path",
    "controller_kind",
    "controller_path_options",
]

#: The closed-loop figures kept per controller and reference.
TRACKING_KEYS = (
    "mean_error_mm",
    "p95_error_mm",
    "measured_mean_error_mm",
    "solve_ms_median",
    "solve_ms_p99",
    "deadline_misses",
    "bound_violations",
)
#: Controller name -> model kind.
CONTROLLERS = {"SSM-MPC": "ssm", "LK-MPC": "koopman", "CC-MPC": "cc"}


class AblationVariant(NamedTuple):
    """An ablation controller: its model ``kind``, ``changes`` to that kind's shared
    hyper-parameters, the input path it is fitted with (``"own"`` or ``"shared"``) and that path's
    ``path_options`` (|u| features, creep filters; see :func:`ssmpc.models.delay.fit_model`)."""

    kind: str
    changes: dict[str, Any]
    input_path: str = "own"
    path_options: Mapping[str, Any] = MappingProxyType({})


#: The paper's SSM: C_r by ridge regression on the derivative residual, its own input path (the dead
#: time only).
_PLAIN_SSM = {"control_fit": "derivative"}
#: The ablation's extra controllers (``ssmpc reproduce --ablation``), each with the same data,
#: dead-time search, reference encoder and tuning as every controller. ``SSM-MPC-plain`` is the
#: paper's SSM (no lag, no creep states, linear inputs: what SSM-MPC is without the shared path and
#: the simulation fit of C_r); the ``+path`` variants put the lag-only shared input path (dead time
#: and a first-order lag chosen together, :class:`ssmpc.models.input_path.InputPathModel`) in front
#: of the paper-plain SSM, the Koopman and the constant-curvature model; the ``+path+creep`` variants
#: the full path (:data:`~ssmpc.models.defaults.FULL_PATH`, SSM-MPC's path) in front of the same three
#: (CC cannot take its |u| features and creep states, the selection reports them unavailable, so its
#: row is the lag-only path's).
ABLATION_VARIANTS: dict[str, AblationVariant] = {
    "SSM-MPC-plain": AblationVariant("ssm", _PLAIN_SSM, "own"),
    "SSM-MPC-plain+path": AblationVariant("ssm", _PLAIN_SSM, "shared"),
    "LK-MPC+path": AblationVariant("koopman", {}, "shared"),
    "CC-MPC+path": AblationVariant("cc", {}, "shared"),
    "SSM-MPC-plain+path+creep": AblationVariant("ssm", _PLAIN_SSM, "shared", FULL_PATH),
    "LK-MPC+path+creep": AblationVariant("koopman", {}, "shared", FULL_PATH),
    "CC-MPC+path+creep": AblationVariant("cc", {}, "shared", FULL_PATH),
}


def controller_kind(controller: str) -> str:
    """The model kind behind a controller name (a main controller or an ablation variant)."""
    if controller in CONTROLLERS:
        return CONTROLLERS[controller]
    if controller in ABLATION_VARIANTS:
        return ABLATION_VARIANTS[controller].kind
    known = [*CONTROLLERS, *ABLATION_VARIANTS]
    raise ValueError(f"unknown controller {controller!r}; expected one of {known}")


def controller_input_path(controller: str) -> str:
    """The input path a controller's model is fitted with, ``"own"`` or ``"shared"``: an ablation
    variant's, or the kind's default (:func:`ssmpc.models.defaults.default_input_path`)."""
    kind = controller_kind(controller)  # validates the name
    variant = ABLATION_VARIANTS.get(controller)
    return default_input_path(kind)[0] if variant is None else variant.input_path


def controller_path_options(controller: str) -> dict[str, Any]:
    """The shared input path's options of a controller's model (``{}``: the lag-only path, or the
    kind's own input path): an ablation variant's, or the kind's default."""
    kind = controller_kind(controller)  # validates the name
    variant = ABLATION_VARIANTS.get(controller)
    return default_input_path(kind)[1] if variant is None else dict(variant.path_options)


#: Model hyper-parameters used for every design (:data:`ssmpc.models.defaults.FIT_DEFAULTS`, shared
#: with ``ssmpc fit``); ``ssmpc reproduce --model-set KIND.KEY=VALUE`` changes them for one run.
MODEL_CONFIGS: dict[str, dict[str, Any]] = {kind: dict(values) for kind, values in FIT_DEFAULTS.items()}


def compare_controllers(
    design: str,
    data_dir: str | Path,
    references: Sequence[str | Trajectory],
    seed: int = 0,
    duration: float | None = None,
    tuning_duration: float = TUNING_DURATION_S,
    grid: dict[str, Sequence[Any]] | None = None,
    controllers: Sequence[str] = tuple(CONTROLLERS),
    progress: bool = True,
    artifacts_dir: str | Path | None = None,
    model_configs: Mapping[str, Mapping[str, Any]] | None = None,
    tuning_amplitude: float = TUNING_AMPLITUDE,
) -> dict[str, Any]:
    """Fit, tune and evaluate each controller; returns a JSON-serialisable result.

    ``model_configs`` (kind -> hyper-parameters) replaces :data:`MODEL_CONFIGS` for the kinds it
    names. ``tuning_amplitude`` is the tuning circle's tension amplitude
    (:func:`~ssmpc.closed_loop.tuning.tuning_reference`).

    ``references`` are names (generated for ``design`` and ``seed``) or reference trajectories
    (keyed by ``metadata['name']``). ``artifacts_dir`` (optional) keeps what the figures need:
    each fitted model as ``<controller>.npz`` and its tracking logs as ``<controller>_tracking.h5``
    (one closed-loop log per reference); their paths are listed under ``controllers[c]["files"]``.
    """
    from ssmpc.testbed import TestbedPlant, load_reference

    data_dir = Path(data_dir)
    decays = read_trajectories(data_dir / "decays.h5")
    forced = read_trajectories(data_dir / "forced.h5")
    plant = TestbedPlant(design, seed=seed + PLANT_SEED_OFFSET)
    latency = plant.design.sensor.latency_s
    tuning = tuning_reference(plant.design, seed=seed, amplitude=tuning_amplitude)
    evaluation = {}
    for ref in references:  # a name, or a ready reference trajectory (named by its metadata)
        if isinstance(ref, Trajectory):
            evaluation[str(ref.metadata.get("name", f"reference_{len(evaluation)}"))] = ref
        else:
            evaluation[ref] = load_reference(ref, plant.design, seed=seed)
    grid = dict(DEFAULT_GRID if grid is None else grid)
    out: dict[str, Any] = {"design": plant.design.name, "seed": seed, "grid": grid, "controllers": {}}
    for controller in controllers:
        kind = controller_kind(controller)
        started = time.perf_counter()
        model_config = dict((model_configs or {}).get(kind, MODEL_CONFIGS[kind]))
        model, delay_report = fit_model(
            kind,
            decays,
            forced,
            model_config,
            input_path=controller_input_path(controller),
            path_options=controller_path_options(controller),
        )
        fit_s = time.perf_counter() - started
        started = time.perf_counter()
        tuned = tune_controller(plant, model, tuning, grid, TUNING_BASE, tuning_duration, seed, latency)
        tune_s = time.perf_counter() - started
        results, logs = {}, []
        for name, reference in evaluation.items():
            run = track(plant, model, reference, tuned.best, duration, seed, latency)
            metrics = run.metrics
            logs.append(run.log.replace(metadata=dict(run.log.metadata, name=name)))
            results[name] = {k: metrics[k] for k in TRACKING_KEYS} | {
                "saturated_fraction": metrics["saturated_fraction"]
            }
            if progress:
                print(
                    f"  {controller:8s} {name:11s} mean {results[name]['mean_error_mm']:.3f} mm", flush=True
                )
        out["controllers"][controller] = {
            "model": model.summary(),
            "model_config": model_config,
            "input_delay": delay_report,
            "tuning": tuned.to_dict(),
            "settings": tuned.best.to_dict(),
            "tracking": results,
            "fit_s": fit_s,
            "tune_s": tune_s,
        }
        if artifacts_dir is not None:
            from ssmpc.datasets import write_trajectories
            from ssmpc.models.io import save_model

            folder = Path(artifacts_dir)
            folder.mkdir(parents=True, exist_ok=True)
            out["controllers"][controller]["files"] = {
                "model": str(save_model(folder / f"{controller}.npz", model)),
                "tracking": str(
                    write_trajectories(
                        folder / f"{controller}_tracking.h5",
                        logs,
                        {"design": plant.design.name, "controller": controller},
                    )
                ),
            }
    return out
