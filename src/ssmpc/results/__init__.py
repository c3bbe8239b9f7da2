"""Experiments that turn the closed loop into results: the controller comparison and ``ssmpc reproduce``."""

from ssmpc.results.comparison import CONTROLLERS, MODEL_CONFIGS, compare_controllers
from ssmpc.results.reproduce import ReproduceConfig, run_reproduce
from ssmpc.results.schema import SCHEMA_VERSION, check_results

__all__ = [
    "CONTROLLERS",
    "MODEL_CONFIGS",
    "SCHEMA_VERSION",
    "ReproduceConfig",
    "check_results",
    "compare_controllers",
    "run_reproduce",
]
