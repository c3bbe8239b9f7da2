"""The laser-spot task's shared tuning procedure: its grid, tuning motion and start time.

:func:`ssmpc.results.spot.tune_spot_controller` runs it.

The grid of :data:`ssmpc.closed_loop.tuning.DEFAULT_GRID` with ``cost="spot"`` is run on a *tuning
motion* (its own motion seed, never evaluated) with the tumour motion known, and the setting with
the smallest spot error *as the tracker measures it* (the measured tip points and the tissue pose,
:func:`ssmpc.spot.task.measured_spot_errors`) is kept; an input weight best at the grid's edge is
tried further out by the tip tuning's extension (:func:`ssmpc.closed_loop.tuning.extend_past_edges`:
up to three grid ratios while the error falls). Every controller gets the same grid, motion,
duration and seed; nothing depends on the design or the model kind.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ssmpc.closed_loop.tuning import DEFAULT_GRID

__all__ = ["OBJECTIVE", "SPOT_GRID", "SPOT_TUNING_MOTION_SEED", "SPOT_TIME_OFFSET_S"]

#: the tip-tracking grid with the spot cost
SPOT_GRID: Mapping[str, Sequence[Any]] = {**DEFAULT_GRID, "cost": ("spot",)}
#: motion seed of the tuning motion (the evaluation uses the reproduce's spot seed)
SPOT_TUNING_MOTION_SEED = 99_001
#: motion time at the start of a spot run: the tissue (and its coil) have been moving 12 s, three
#: breaths of the default motion, so the predictor has its history from the first step
SPOT_TIME_OFFSET_S = 12.0
OBJECTIVE = "measured_mean_error_mm"
