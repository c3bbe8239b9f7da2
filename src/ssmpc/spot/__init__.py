"""The laser spot as a model output: geometry, the ``cost="spot"`` MPC and the tumour's horizon."""

from ssmpc.spot.cost import SpotController, SpotCost
from ssmpc.spot.geometry import SpotMissError, TissueSurface, spot_jacobian_state, spot_on_surface
from ssmpc.spot.tumour import (
    InsufficientHistory,
    KnownTumour,
    PeriodicPredictor,
    PredictedTumour,
    TissueSensor,
)

__all__ = [
    "InsufficientHistory",
    "KnownTumour",
    "PeriodicPredictor",
    "PredictedTumour",
    "SpotController",
    "SpotCost",
    "SpotMissError",
    "TissueSensor",
    "TissueSurface",
    "spot_jacobian_state",
    "spot_on_surface",
]
