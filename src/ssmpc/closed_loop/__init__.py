"""The closed loop: plant -> sensor -> encoder -> MPC -> actuators, its settings and their tuning."""

from ssmpc.closed_loop.faults import FailingController, FaultyPlant
from ssmpc.closed_loop.loop import ClosedLoopResult, Plant, reference_states, run_closed_loop, track
from ssmpc.closed_loop.model_plant import ModelPlant
from ssmpc.closed_loop.settings import TrackingSettings, build_controller, state_weights
from ssmpc.closed_loop.tuning import (
    DEFAULT_GRID,
    TuningResult,
    settings_grid,
    tune_controller,
    tuning_reference,
)

__all__ = [
    "DEFAULT_GRID",
    "ClosedLoopResult",
    "FailingController",
    "FaultyPlant",
    "ModelPlant",
    "Plant",
    "TrackingSettings",
    "TuningResult",
    "build_controller",
    "reference_states",
    "run_closed_loop",
    "settings_grid",
    "state_weights",
    "track",
    "tune_controller",
    "tuning_reference",
]
