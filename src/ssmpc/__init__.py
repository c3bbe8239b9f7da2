"""ssmpc: motion compensation with soft laser manipulators using data-driven surrogate models.

The public Python API (imported lazily: ``import ssmpc`` stays fast)::

    from ssmpc import load_real_data, fit_model, SSMModel, TestbedPlant, generate_reference, track

    decays, forced = load_real_data()                     # the bundled real measurements
    model, report = fit_model("ssm", decays, forced)      # any kind: "ssm", "koopman", "cc"
    plant = TestbedPlant("diamond_70A")                   # or your own Plant (reset/step/bounds)
    result = track(plant, model, generate_reference("circle_2s", "diamond_70A"))
    result.metrics["mean_error_mm"]

See ``examples/`` for whole scripts and the README for the command line.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    # datasets
    "Trajectory": "ssmpc.datasets",
    "load_real_data": "ssmpc.datasets",
    "real_data_path": "ssmpc.datasets",
    "read_trajectories": "ssmpc.datasets",
    "write_trajectories": "ssmpc.datasets",
    # models
    "SurrogateModel": "ssmpc.models",
    "SSMModel": "ssmpc.models.ssm",
    "KoopmanModel": "ssmpc.models.koopman",
    "ConstantCurvatureModel": "ssmpc.models.constant_curvature",
    "fit_model": "ssmpc.models.delay",
    "load_model": "ssmpc.models",
    "save_model": "ssmpc.models",
    "model_class": "ssmpc.models",
    "prediction_errors": "ssmpc.models",
    # control
    "MPCProblem": "ssmpc.control",
    "MPCController": "ssmpc.control",
    "SQPSolver": "ssmpc.control",
    # closed loop
    "Plant": "ssmpc.closed_loop",
    "ModelPlant": "ssmpc.closed_loop",
    "TrackingSettings": "ssmpc.closed_loop",
    "ClosedLoopResult": "ssmpc.closed_loop",
    "build_controller": "ssmpc.closed_loop",
    "run_closed_loop": "ssmpc.closed_loop",
    "track": "ssmpc.closed_loop",
    "tune_controller": "ssmpc.closed_loop",
    # testbed
    "TestbedPlant": "ssmpc.testbed",
    "load_design": "ssmpc.testbed",
    "generate_reference": "ssmpc.testbed",
    "ProtocolConfig": "ssmpc.testbed.protocols",
    "collect_decays": "ssmpc.testbed.protocols",
    "collect_forced": "ssmpc.testbed.protocols",
}

__all__ = [
    "__version__",
    "ClosedLoopResult",
    "ConstantCurvatureModel",
    "KoopmanModel",
    "MPCController",
    "MPCProblem",
    "ModelPlant",
    "Plant",
    "ProtocolConfig",
    "SQPSolver",
    "SSMModel",
    "SurrogateModel",
    "TestbedPlant",
    "TrackingSettings",
    "Trajectory",
    "build_controller",
    "collect_decays",
    "collect_forced",
    "fit_model",
    "generate_reference",
    "load_design",
    "load_model",
    "load_real_data",
    "model_class",
    "prediction_errors",
    "read_trajectories",
    "real_data_path",
    "run_closed_loop",
    "save_model",
    "track",
    "tune_controller",
    "write_trajectories",
]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load on first use
    from ssmpc.closed_loop import (
        ClosedLoopResult,
        ModelPlant,
        Plant,
        TrackingSettings,
        build_controller,
        run_closed_loop,
        track,
        tune_controller,
    )
    from ssmpc.control import MPCController, MPCProblem, SQPSolver
    from ssmpc.datasets import (
        Trajectory,
        load_real_data,
        read_trajectories,
        real_data_path,
        write_trajectories,
    )
    from ssmpc.models import SurrogateModel, load_model, model_class, prediction_errors, save_model
    from ssmpc.models.constant_curvature import ConstantCurvatureModel
    from ssmpc.models.delay import fit_model
    from ssmpc.models.koopman import KoopmanModel
    from ssmpc.models.ssm import SSMModel
    from ssmpc.testbed import TestbedPlant, generate_reference, load_design
    from ssmpc.testbed.protocols import ProtocolConfig, collect_decays, collect_forced


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ssmpc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
