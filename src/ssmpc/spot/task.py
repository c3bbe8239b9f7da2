"""The laser-spot task with ``cost="spot"``: the spot MPC of a :class:`~ssmpc.results.spot.LaserSpotPlant`.

:func:`spot_controller_factory` gives :func:`ssmpc.closed_loop.track` its ``make_controller``: the
ordinary MPC of the model (:func:`~ssmpc.closed_loop.settings.build_controller`) with the spot's
state weight, wrapped in a :class:`~ssmpc.spot.cost.SpotController` fed by the tumour source of the
``mode`` (``"known"`` or ``"predicted"``, :mod:`ssmpc.spot.tumour`). The same code serves every
surrogate. :func:`measured_spot_errors` is what a real system sees (the tracker's tip points and
the tissue pose), the tuning objective.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmpc.closed_loop.settings import build_controller
from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS
from ssmpc.spot.cost import SpotController, SpotCost
from ssmpc.spot.geometry import SpotMissError, TissueSurface, spot_on_surface
from ssmpc.spot.tumour import KnownTumour, PeriodicPredictor, PredictedTumour, TissueSensor
from ssmpc.testbed.tissue import quat_to_matrix

__all__ = ["MODES", "measured_spot_errors", "spot_controller_factory", "tip_variance"]

MODES = ("known", "predicted")
#: seed offset of the tissue coil's noise (independent of the tip tracker's)
TISSUE_SENSOR_SEED_OFFSET = 7919


def tip_variance(model: Any, x_ref: np.ndarray) -> float:
    """Spread of the decoded tip along the reference (summed over the axes), as ``cost="tip"`` uses."""
    names = list(model.measurement_names_)
    z = np.asarray(model.decode(np.asarray(x_ref, float)), float)[:, [names.index(c) for c in TIP_CHANNELS]]
    return max(float(np.sum(np.var(z, axis=0))), 1e-12)


def spot_controller_factory(wrapped: Any, mode: str = "known", seed: int = 0) -> Any:
    """``make_controller`` for :func:`ssmpc.closed_loop.track` on a LaserSpotPlant ``wrapped``."""
    if mode not in MODES:
        raise ValueError(f"`mode` must be one of {MODES}; received {mode!r}")

    def make(
        model: Any,
        settings: Any,
        dt: float,
        u_min: np.ndarray,
        u_max: np.ndarray,
        x_ref: np.ndarray,
        x_rest: np.ndarray | None,
        latency_s: float,
    ) -> SpotController:
        driver = wrapped.driver
        surface = TissueSurface.from_design(wrapped.plant.design)
        rest_rotation = quat_to_matrix(np.asarray(driver.rest_quaternion, float))
        cost = SpotCost(
            model,
            surface,
            driver.tumour_point_mm,
            np.mean(x_ref, axis=0),
            driver.rest_position_mm,
            rest_rotation,
        )
        controller = build_controller(
            model, settings, dt, u_min, u_max, x_ref, x_rest, Q=cost.weights(tip_variance(model, x_ref))
        )
        delay_steps = int(model.input_delay_)
        known = KnownTumour(driver, dt, settings.horizon, delay_steps, latency_s, wrapped.time_offset_s)
        tumour: Any = known
        if mode == "predicted":
            sensor = TissueSensor(
                driver, wrapped.plant.design.sensor, np.random.default_rng(seed + TISSUE_SENSOR_SEED_OFFSET)
            )
            predictor = PeriodicPredictor()
            tumour = PredictedTumour(known, sensor, predictor, pre_observe_s=predictor.window_s)
        return SpotController(controller, cost, tumour, x_ref, delay_steps)

    return make


def measured_spot_errors(wrapped: Any, log: Any, latency_s: float) -> np.ndarray:
    """Spot error (mm) per logged step from the *measured* tip points and the tissue pose they see.

    The frame logged at step ``k`` shows the tip at ``k dt - latency_s``; the tissue pose of that
    motion time is used. NaN for a dropped frame or a missed face.
    """
    driver = wrapped.driver
    surface = TissueSurface.from_design(wrapped.plant.design)
    target = surface.uv(driver.tumour_point_mm)
    tip = log.channels([f"meas:{c}" for c in TIP_CHANNELS])
    tip2 = log.channels([f"meas:{c}" for c in TIP2_CHANNELS])
    times = np.clip(wrapped.time_offset_s + log.time - latency_s, 0.0, None)
    positions, quaternions = driver.tissue_pose(times)
    rotations = quat_to_matrix(quaternions)
    errors = np.full(len(times), np.nan)
    for k in range(len(times)):
        if not (np.all(np.isfinite(tip[k])) and np.all(np.isfinite(tip2[k]))):
            continue
        try:
            uv, _, _ = spot_on_surface(tip[k], tip2[k], positions[k], rotations[k], surface)
        except SpotMissError:
            continue
        errors[k] = float(np.linalg.norm(uv - target))
    return errors
