"""One tuning procedure for the laser-spot task, shared by every controller.

The grid of :data:`ssmpc.closed_loop.tuning.DEFAULT_GRID` with ``cost="spot"`` is run on a *tuning
motion* (its own motion seed, never evaluated) with the tumour motion known, and the setting with
the smallest spot error *as the tracker measures it* (the measured tip points and the tissue pose,
:func:`ssmpc.spot.task.measured_spot_errors`) is kept. Every controller gets the same grid, motion,
duration and seed; nothing depends on the design or the model kind.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ssmpc.closed_loop.settings import TrackingSettings
from ssmpc.closed_loop.tuning import DEFAULT_GRID, TUNING_BASE, TuningResult, settings_grid

__all__ = ["SPOT_GRID", "SPOT_TUNING_MOTION_SEED", "SPOT_TIME_OFFSET_S", "tune_spot_controller"]

#: the tip-tracking grid with the spot cost
SPOT_GRID: Mapping[str, Sequence[Any]] = {**DEFAULT_GRID, "cost": ("spot",)}
#: motion seed of the tuning motion (the evaluation uses the reproduce's spot seed)
SPOT_TUNING_MOTION_SEED = 99_001
#: motion time at the start of a spot run: the tissue (and its coil) have been moving 12 s, three
#: breaths of the default motion, so the predictor has its history from the first step
SPOT_TIME_OFFSET_S = 12.0
OBJECTIVE = "measured_mean_error_mm"


def tune_spot_controller(
    make_plant: Callable[[], Any],
    model: Any,
    duration: float = 6.0,
    seed: int = 0,
    grid: Mapping[str, Sequence[Any]] = SPOT_GRID,
    base: TrackingSettings | None = None,
    motion_seed: int = SPOT_TUNING_MOTION_SEED,
) -> TuningResult:
    """Run every setting of ``grid`` on the tuning motion; keep the best by the measured spot error."""
    from ssmpc.results.spot import run_laser_spot

    table = []
    best: tuple[float, TrackingSettings] | None = None
    for settings in settings_grid(grid, base or TUNING_BASE):
        try:
            figures = run_laser_spot(
                make_plant(),
                model,
                settings,
                duration,
                seed=seed,
                motion_seed=motion_seed,
                mode="known",
                time_offset_s=SPOT_TIME_OFFSET_S,
            )
            score = float(figures[OBJECTIVE])
        except (ValueError, FloatingPointError, ArithmeticError) as error:
            figures, score = {"error": str(error)}, math.inf
        if not math.isfinite(score):
            score = math.inf
        row = {"settings": settings.to_dict(), "score": score}
        row |= {k: figures[k] for k in ("mean_error_mm", "p95_error_mm") if k in figures}
        table.append(row)
        if best is None or score < best[0]:
            best = (score, settings)
    assert best is not None  # settings_grid never returns an empty list
    return TuningResult(
        best=best[1], table=table, reference=f"laser_spot_motion_seed_{motion_seed}", objective=OBJECTIVE
    )
