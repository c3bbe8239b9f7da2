"""The laser-spot task: keep the laser spot on a tumour point of tissue moved by the Stewart platform.

The tissue (mocap body ``tissue`` of the plant's MuJoCo model) follows a respiration + heartbeat
:class:`~ssmpc.testbed.tissue.TumourMotion` played by a :class:`~ssmpc.testbed.tissue.StewartPlatform`,
about the tissue's home pose in front of the resting tip. The tumour point is where the fibre axis
hits the tissue at rest. With ``cost="spot"`` (the reproduce's choice, :func:`run_spot_task`) the MPC
weighs the spot its model predicts against the tumour point (:mod:`ssmpc.spot`), the tumour's
horizon known or predicted from a tissue coil; with the other costs it tracks the tip reference of
:func:`~ssmpc.testbed.spot_task.tip_reference_from_driver` (constant fibre axis: its direction at
rest). Both run in the ordinary closed loop (:func:`ssmpc.closed_loop.track`);
:class:`LaserSpotPlant` wraps the plant so that after every step the tissue is moved to its pose
at the plant's time and the laser spot is cast on the plant's MuJoCo model
(:func:`ssmpc.testbed.laser.laser_spot`), giving the spot-to-tumour error in the tissue frame at
every step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ssmpc.closed_loop import TrackingSettings, track
from ssmpc.closed_loop.tuning import (
    EXTENDABLE,
    MAX_EXTENSIONS,
    TUNING_BASE,
    TuningResult,
    extend_past_edges,
    settings_grid,
)
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel

__all__ = ["LaserSpotPlant", "run_laser_spot", "run_spot_task", "spot_metrics", "tune_spot_controller"]

#: Seconds after the start that the spot metrics leave out (the loop starts at rest).
SPOT_SKIP_S = 1.0


class LaserSpotPlant:
    """A :class:`~ssmpc.testbed.TestbedPlant` whose tissue moves; records the spot error every step.

    Everything but ``reset``/``step`` is the wrapped plant's. After :meth:`reset` the tissue is at
    its rest pose (the plant's ``tissue_home_mm``); after each :meth:`step` it is at its pose at the
    plant's time and ``spot_times``/``spot_errors_mm``/``spot_tissue_mm`` get one row each (NaN on a
    miss).
    """

    def __init__(
        self, plant: Any, motion_seed: int = 0, motion_config: Any = None, time_offset_s: float = 0.0
    ) -> None:

        from ssmpc.testbed.tissue import StewartPlatform, TissueDriver, TumourMotion

        if not (isinstance(time_offset_s, int | float) and np.isfinite(time_offset_s) and time_offset_s >= 0):
            raise ValueError(f"`time_offset_s` must be a number of seconds >= 0; received {time_offset_s!r}")
        #: motion time at the plant's time 0 (the tissue has been moving before the run starts)
        self.time_offset_s = float(time_offset_s)
        self.plant = plant
        plant.reset(seed=0)
        # the driver moves the tissue about its current pose: the home pose reset() placed it at
        self.motion = TumourMotion(motion_config, seed=motion_seed)
        self.driver = TissueDriver(plant.model, plant.data, self.motion, StewartPlatform())
        self._clear()

    def __getattr__(self, name: str) -> Any:
        if name == "plant":  # not yet set (during unpickling or __init__)
            raise AttributeError(name)
        return getattr(self.plant, name)

    def _clear(self) -> None:
        self.spot_times: list[float] = []
        self.spot_errors_mm: list[float] = []
        self.spot_tissue_mm: list[np.ndarray] = []

    def reset(self, seed: int | None = None) -> np.ndarray:
        z = self.plant.reset(seed=seed)
        self.driver.update(self.time_offset_s, check=False)
        self._clear()
        return z

    def spot_error(self) -> tuple[float, np.ndarray]:
        """Spot-to-tumour distance (mm) now and the spot in the tissue frame (NaN on a miss)."""
        from ssmpc.testbed.laser import laser_spot, spot_error_mm

        spot = laser_spot(self.plant.model, self.plant.data)
        return spot_error_mm(spot, self.driver.tumour_point_mm), np.array(spot.tissue_mm)

    def step(self, command: np.ndarray) -> np.ndarray:
        z = self.plant.step(command)
        self.driver.update(self.time_offset_s + float(self.plant.time), check=False)
        error, where = self.spot_error()
        self.spot_times.append(float(self.plant.time))
        self.spot_errors_mm.append(error)
        self.spot_tissue_mm.append(where)
        return z

    def tip_reference(self, duration: float) -> Trajectory:
        """The tip reference (tip and tip2 channels) over ``[0, duration]`` s on the tracker grid."""
        from ssmpc.testbed.spot_task import tip_reference_from_driver

        self.reset(seed=0)
        time = np.arange(int(round(duration / self.plant.sample_period)) + 1) * self.plant.sample_period
        self.driver.check(self.time_offset_s + duration)
        reference = tip_reference_from_driver(
            self.driver, time + self.time_offset_s, fibre_axis="rest", with_tip2=True
        )
        return reference.replace(time=time, metadata=dict(reference.metadata, name="laser_spot"))


def spot_metrics(errors_mm: np.ndarray, times: np.ndarray, skip_s: float = SPOT_SKIP_S) -> dict[str, float]:
    """Mean / p95 / max spot error after ``skip_s`` and the fraction of steps the beam hit the tissue."""
    errors_mm, times = np.asarray(errors_mm, float), np.asarray(times, float)
    kept = errors_mm[times >= skip_s]
    hits = kept[np.isfinite(kept)]
    if hits.size == 0:
        return {
            "mean_error_mm": float("nan"),
            "p95_error_mm": float("nan"),
            "max_error_mm": float("nan"),
            "hit_fraction": 0.0,
        }
    return {
        "mean_error_mm": float(np.mean(hits)),
        "p95_error_mm": float(np.percentile(hits, 95)),
        "max_error_mm": float(np.max(hits)),
        "hit_fraction": float(hits.size / max(kept.size, 1)),
    }


def run_laser_spot(
    plant: Any,
    model: SurrogateModel,
    settings: TrackingSettings,
    duration: float,
    seed: int = 0,
    motion_seed: int = 0,
    latency_s: float | None = None,
    mode: str = "known",
    time_offset_s: float = 0.0,
) -> dict[str, Any]:
    """Track the laser-spot task for ``duration`` s; the spot error and the tip error.

    With ``settings.cost="spot"`` the MPC weighs the predicted spot's distance to the tumour point
    (:mod:`ssmpc.spot`), the tumour's horizon ``mode`` being ``"known"`` or ``"predicted"`` (from a
    tissue coil); otherwise it tracks the tip reference of the constant-fibre-axis approximation
    (``mode`` is then only recorded). ``time_offset_s`` is the motion time at the start (the tissue
    has been moving, and the tissue coil observing it, that long).

    Returns JSON-ready figures: ``mean_error_mm``/``p95_error_mm``/``max_error_mm``/``hit_fraction``
    of the spot-to-tumour distance (after :data:`SPOT_SKIP_S`), the same for the tip left at rest
    (``uncompensated``: no control, the tissue moving under a still beam), the spot error the
    tracker measures (``measured_mean_error_mm``), the closed loop's tip tracking figures (``tip``)
    and the per-step series (``series``: time, spot error, spot in the tissue frame) for plots.
    """
    from ssmpc.spot.task import MODES, measured_spot_errors, spot_controller_factory

    if not (isinstance(duration, int | float) and np.isfinite(duration) and duration > SPOT_SKIP_S):
        raise ValueError(f"`duration` must be a number of seconds > {SPOT_SKIP_S}; received {duration!r}")
    if mode not in MODES:
        raise ValueError(f"`mode` must be one of {MODES}; received {mode!r}")
    wrapped = LaserSpotPlant(plant, motion_seed=motion_seed, time_offset_s=time_offset_s)
    dt = float(plant.sample_period)
    # the horizon looks ahead of the run: give the (non-periodic) reference room for it
    reference = wrapped.tip_reference(duration + (settings.horizon + 10) * dt + 1.0)
    # no compensation: the tip stays at rest while the tissue moves
    wrapped.reset(seed=seed)
    times = np.arange(1, int(round(duration / dt)) + 1) * dt
    still = []
    for t in times:
        wrapped.driver.update(wrapped.time_offset_s + float(t), check=False)
        still.append(wrapped.spot_error()[0])
    uncompensated = spot_metrics(np.array(still), times)
    if latency_s is None:
        latency_s = float(getattr(plant, "latency_s", 0.0))
    make = spot_controller_factory(wrapped, mode, seed) if settings.cost == "spot" else None
    result = track(wrapped, model, reference, settings, duration, seed, latency_s, make_controller=make)
    errors, when = np.array(wrapped.spot_errors_mm), np.array(wrapped.spot_times)
    metrics = spot_metrics(errors, when)
    measured = measured_spot_errors(wrapped, result.log, latency_s)
    metrics["measured_mean_error_mm"] = spot_metrics(measured, result.log.time)["mean_error_mm"]
    tip_keys = (
        "mean_error_mm",
        "p95_error_mm",
        "solve_ms_median",
        "solve_ms_p99",
        "deadline_misses",
        "bound_violations",
        "fallbacks",
    )
    log = result.log
    tip_true = log.channels(["true:tip_x", "true:tip_y", "true:tip_z"])
    tip_ref = log.channels(["ref:tip_x", "ref:tip_y", "ref:tip_z"])
    tip_error = np.linalg.norm(tip_true - tip_ref, axis=1)
    kept = log.time >= SPOT_SKIP_S
    return {
        **metrics,
        "uncompensated": uncompensated,
        "cost": settings.cost,
        "mode": mode,
        "tip": {k: result.metrics[k] for k in tip_keys}
        | {
            "mean_error_mm": float(np.nanmean(tip_error[kept])),
            "p95_error_mm": float(np.nanpercentile(tip_error[kept], 95)),
        },
        "tumour_point_tissue_mm": np.asarray(wrapped.driver.tumour_point_mm, float).tolist(),
        "motion": wrapped.motion.config.to_dict(),
        "motion_seed": int(motion_seed),
        "time_offset_s": wrapped.time_offset_s,
        "duration_s": float(duration),
        "skip_s": SPOT_SKIP_S,
        "series": {
            "time_s": when.tolist(),
            "error_mm": errors.tolist(),
            "uncompensated_mm": still,
            "spot_tissue_mm": np.array(wrapped.spot_tissue_mm).tolist(),
        },
    }


def run_spot_task(
    design: Any,
    model: SurrogateModel,
    duration: float,
    seed: int = 0,
    tuning_duration: float = 6.0,
    grid: Any = None,
    modes: tuple[str, ...] = ("known", "predicted"),
) -> dict[str, Any]:
    """The laser-spot task with ``cost="spot"``: tune by the shared procedure, then evaluate each mode.

    Tuning: :func:`tune_spot_controller` on the tuning motion (never evaluated),
    known motion. Evaluation: motion seed ``seed``, each of ``modes``, from motion time
    :data:`~ssmpc.spot.tuning.SPOT_TIME_OFFSET_S`. Returns ``{"settings", "tuning", <mode>: figures}``
    (figures as :func:`run_laser_spot`, with ``series``).
    """
    from ssmpc.spot.tuning import SPOT_GRID, SPOT_TIME_OFFSET_S
    from ssmpc.testbed import TestbedPlant

    tuned = tune_spot_controller(
        lambda: TestbedPlant(design, seed=seed), model, tuning_duration, seed, grid or SPOT_GRID
    )
    out: dict[str, Any] = {"settings": tuned.best.to_dict(), "tuning": tuned.to_dict()}
    for mode in modes:
        plant = TestbedPlant(design, seed=seed)
        out[mode] = run_laser_spot(
            plant,
            model,
            tuned.best,
            duration,
            seed=seed,
            motion_seed=seed,
            latency_s=plant.design.sensor.latency_s,
            mode=mode,
            time_offset_s=SPOT_TIME_OFFSET_S,
        )
    return out


def tune_spot_controller(
    make_plant: Callable[[], Any],
    model: Any,
    duration: float = 6.0,
    seed: int = 0,
    grid: Mapping[str, Sequence[Any]] | None = None,
    base: TrackingSettings | None = None,
    motion_seed: int | None = None,
    extend: Sequence[str] = EXTENDABLE,
    max_extensions: int = MAX_EXTENSIONS,
) -> TuningResult:
    """Run every setting of ``grid`` on the tuning motion; keep the best by the measured spot error
    (the procedure of :mod:`ssmpc.spot.tuning`, the same for every controller), with the tip
    tuning's edge extension (:func:`~ssmpc.closed_loop.tuning.extend_past_edges`: an input weight
    best at the grid's edge is tried further out)."""
    from ssmpc.spot.tuning import OBJECTIVE, SPOT_GRID, SPOT_TIME_OFFSET_S, SPOT_TUNING_MOTION_SEED

    grid = SPOT_GRID if grid is None else grid
    motion_seed = SPOT_TUNING_MOTION_SEED if motion_seed is None else motion_seed
    table = []
    best: tuple[float, TrackingSettings] | None = None

    def evaluate(settings: TrackingSettings, extension: bool = False) -> float:
        nonlocal best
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
        if extension:
            row["extension"] = True
        table.append(row)
        if best is None or score < best[0]:
            best = (score, settings)
        return score

    for settings in settings_grid(grid, base or TUNING_BASE):
        evaluate(settings)

    def current() -> tuple[float, TrackingSettings]:
        assert best is not None  # settings_grid never returns an empty list
        return best

    extend_past_edges(grid, current, evaluate, extend, max_extensions)
    best = current()
    return TuningResult(
        best=best[1], table=table, reference=f"laser_spot_motion_seed_{motion_seed}", objective=OBJECTIVE
    )
