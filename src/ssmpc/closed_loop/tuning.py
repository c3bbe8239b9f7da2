"""One tuning procedure for every controller (SSM-MPC, LK-MPC, CC-MPC).

A small grid over :class:`~ssmpc.closed_loop.settings.TrackingSettings` is run in closed loop on a
*tuning* reference that is not in the evaluation set (a 3 s circle of another amplitude), and the
setting with the smallest tracking error *as the tracker measures it* is kept (the true tip is not
observable on a real robot, so it is not used to choose). Every controller gets the same grid, the
same reference, the same duration and the same seed; the chosen settings are recorded beside the
results.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ssmpc.closed_loop.loop import Plant, track
from ssmpc.closed_loop.settings import TrackingSettings
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel

__all__ = [
    "DEFAULT_GRID",
    "EXTENDABLE",
    "MAX_EXTENSIONS",
    "PLANT_SEED_OFFSET",
    "TUNING_AMPLITUDE",
    "TUNING_BASE",
    "TUNING_DURATION_S",
    "TuningResult",
    "settings_grid",
    "extend_past_edges",
    "tune_controller",
    "tuning_reference",
]

#: The grid every controller is tuned over. A key ``"a+b"`` varies fields ``a`` and ``b`` together
#: (its values are pairs): the estimator is either the plain encoder or the EKF with the
#: offset-free disturbance estimate. The input weight spans three decades because the best value
#: differs between models and designs (the shipped designs' tunings picked values from 0.001, CC on
#: two designs, to 1.0; below 0.001 a cable pair's co-contraction is left free and noise amplified).
#: The horizon is fixed at 20 steps (0.5 s; horizons 10 and 20 scored within 1 % of each other).
DEFAULT_GRID: Mapping[str, Sequence[Any]] = {
    "horizon": (20,),
    "r_weight": (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0),
    "cost": ("state", "tip"),
    "estimator+disturbance": (("encoder", False), ("ekf", True)),
}
#: The settings the grid varies (the EKF's disturbance random walk as measured to work, 0.03 mm).
TUNING_BASE = TrackingSettings(disturbance_noise_mm=0.03)
#: What the tuning minimises (available on a real robot too).
OBJECTIVE = "measured_mean_error_mm"
#: Grid axes that the tuning extends past their edge when the best value sits there (geometric).
EXTENDABLE: tuple[str, ...] = ("r_weight",)
#: At most this many steps past each edge.
MAX_EXTENSIONS = 3
#: The tuning circle's tension amplitude (fraction of the tension range; the references' default is 0.35).
TUNING_AMPLITUDE = 0.3
#: Closed-loop seconds per grid point (the reproduce's and ``ssmpc tune``'s).
TUNING_DURATION_S = 6.0
#: The testbed plant of a closed-loop run with seed ``s`` is built with seed ``s + 1`` in the
#: reproduce, ``ssmpc tune`` and ``ssmpc track`` alike. (:func:`~ssmpc.closed_loop.track` then
#: resets it with ``s``, which sets its noise: the run's noise follows ``s``, the same everywhere.)
PLANT_SEED_OFFSET = 1


@dataclasses.dataclass(frozen=True)
class TuningResult:
    """The chosen settings and every setting's figures."""

    best: TrackingSettings
    table: list[dict[str, Any]]
    reference: str
    objective: str = OBJECTIVE

    def to_dict(self) -> dict[str, Any]:
        return {
            "best": self.best.to_dict(),
            "reference": self.reference,
            "objective": self.objective,
            "table": self.table,
        }


def settings_grid(
    grid: Mapping[str, Sequence[Any]], base: TrackingSettings | None = None
) -> list[TrackingSettings]:
    """Every combination of ``grid`` values on top of ``base`` (validated)."""
    base = base or TUNING_BASE
    known = set(base.to_dict())
    fields = {key: key.split("+") for key in grid}
    unknown = sorted({f for names in fields.values() for f in names} - known)
    if unknown:
        raise ValueError(f"unknown tuning parameter(s) {unknown}; expected some of {sorted(known)}")
    for key, values in grid.items():
        if len(values) == 0:
            raise ValueError(f"tuning grid `{key}` must list at least one value; received none")
        if len(fields[key]) > 1 and any(
            not isinstance(v, Sequence) or isinstance(v, str) or len(v) != len(fields[key]) for v in values
        ):
            raise ValueError(
                f"tuning grid `{key}` varies {len(fields[key])} fields together: every value must be a "
                f"sequence of {len(fields[key])}; received {list(values)!r}"
            )
    keys = list(grid)
    settings = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        changes: dict[str, Any] = {}
        for key, value in zip(keys, combo, strict=True):
            names = fields[key]
            changes |= dict(zip(names, value, strict=True)) if len(names) > 1 else {key: value}
        settings.append(dataclasses.replace(base, **changes))
    return settings


def tuning_reference(design: Any, seed: int = 0, amplitude: float = TUNING_AMPLITUDE) -> Trajectory:
    """The tuning reference of a testbed design: a 3 s circle at ``amplitude`` of the tension range."""
    from ssmpc.testbed.references import ReferenceSpec, generate_reference

    ok = isinstance(amplitude, int | float) and not isinstance(amplitude, bool) and 0 < amplitude <= 1
    if not ok:
        raise ValueError(f"`amplitude` must be in (0, 1] (of the tension range); received {amplitude!r}")
    spec = ReferenceSpec(name="tuning_circle_3s", shape="circle", period_s=3.0, amplitude=float(amplitude))
    return generate_reference(spec, design, seed=seed)


def tune_controller(
    plant: Plant | None,
    model: SurrogateModel,
    reference: Trajectory,
    grid: Mapping[str, Sequence[Any]] = DEFAULT_GRID,
    base: TrackingSettings | None = None,
    duration: float | None = None,
    seed: int = 0,
    latency_s: float | None = None,
    extend: Sequence[str] = EXTENDABLE,
    max_extensions: int = MAX_EXTENSIONS,
    run: Callable[[TrackingSettings], Mapping[str, Any]] | None = None,
) -> TuningResult:
    """Run every setting of ``grid`` on ``reference`` and keep the best by the measured error.

    ``run(settings) -> metrics`` replaces the closed loop on ``plant`` (e.g. a run on a rig through
    its safety layer, :func:`~ssmpc.closed_loop.runtime.run_on_rig`); a ``ValueError`` from it scores
    the setting as failed, anything else ends the tuning.

    When the best value of a geometric grid axis named in ``extend`` (the input weight) sits at
    the axis' edge, the search continues outward along that axis with the same ratio, the other
    fields held at the best setting's, while the score improves (at most ``max_extensions``
    steps per axis). Rows found so are marked ``"extension": True`` in the table.
    """
    table: list[dict[str, Any]] = []
    best: tuple[float, TrackingSettings] | None = None

    def evaluate(settings: TrackingSettings, extension: bool = False) -> float:
        nonlocal best
        try:
            if run is not None:
                metrics = dict(run(settings))
            else:
                metrics = track(plant, model, reference, settings, duration, seed, latency_s).metrics
            score = float(metrics[OBJECTIVE])
        except (ValueError, FloatingPointError, ArithmeticError) as error:
            metrics, score = {"error": str(error)}, math.inf
        if not math.isfinite(score):
            score = math.inf
        row: dict[str, Any] = {"settings": settings.to_dict(), "score": score}
        row |= {k: metrics[k] for k in ("mean_error_mm", "p95_error_mm", "solve_ms_median") if k in metrics}
        if extension:
            row["extension"] = True
        table.append(row)
        if best is None or score < best[0]:
            best = (score, settings)
        return score

    for settings in settings_grid(grid, base):
        evaluate(settings)
    assert best is not None  # settings_grid never returns an empty list

    def current() -> tuple[float, TrackingSettings]:
        assert best is not None
        return best

    extend_past_edges(grid, current, evaluate, extend, max_extensions)
    return TuningResult(best=current()[1], table=table, reference=str(reference.metadata.get("name", "")))


def extend_past_edges(
    grid: Mapping[str, Sequence[Any]],
    best: Callable[[], tuple[float, TrackingSettings]],
    evaluate: Callable[[TrackingSettings, bool], float],
    extend: Sequence[str] = EXTENDABLE,
    max_extensions: int = MAX_EXTENSIONS,
) -> None:
    """The edge extension of every tuning (tip tracking and the laser spot alike).

    For each geometric axis in ``extend`` whose best value (``best()``: the current best score and
    settings) sits at an edge of ``grid``, ``evaluate(candidate, True)`` is called one grid ratio
    further out, the other fields held at the best setting's, while the score improves (at most
    ``max_extensions`` steps per edge).
    """
    for key in extend:
        values = sorted(float(v) for v in grid.get(key, ()))
        if len(values) < 2 or values[0] <= 0:
            continue
        for edge, ratio in ((values[0], values[0] / values[1]), (values[-1], values[-1] / values[-2])):
            value, score = edge, best()[0]
            for _ in range(max_extensions):
                if not math.isclose(getattr(best()[1], key), value):
                    break  # the best is not (or no longer) at this edge
                value *= ratio
                candidate = dataclasses.replace(best()[1], **{key: value})
                if evaluate(candidate, True) >= score:
                    break
                score = best()[0]
