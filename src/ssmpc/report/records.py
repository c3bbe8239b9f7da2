"""Frozen, typed views of ``results.json`` (:mod:`ssmpc.results.schema`): what the results layer
hands the report, and all the report reads. Each record has ``to_dict`` / ``from_dict``;
``ReproduceResults.from_dict(d).to_dict() == d`` for what ``ssmpc reproduce`` writes (NaN is null
in the file). Frozen: no field can be reassigned, the nested containers are read-only views, and
``from_dict`` / ``to_dict`` copy, so a record shares no state with its caller. Defined here, beside
their reader, so that results -> report stays one way."""

from __future__ import annotations

import copy
import dataclasses
import types
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Self, TypeVar

__all__ = [
    "ControllerSummary",
    "Goal",
    "LaserSpotFigures",
    "PredictionFigures",
    "ReproduceResults",
    "SpotPrediction",
    "StepTiming",
    "TrackingFigures",
    "as_results",
]

R = TypeVar("R")


class _Record:
    """``to_dict`` / ``from_dict`` of a flat frozen dataclass; the fields in ``optional`` are left
    out of ``to_dict`` when None (results.json omits those keys when it has no value)."""

    optional: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Self:
        """The record of ``values``; a key that is no field raises ValueError (absent keys: None)."""
        fields = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {unknown}; expected keys among {fields}")
        return cls(**{k: _frozen(v) for k, v in copy.deepcopy(dict(values)).items()})

    def to_dict(self) -> dict[str, Any]:
        """The record as results.json holds it (a copy)."""
        out = {}
        for field in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, field.name)
            if value is None and field.name in self.optional:
                continue
            out[field.name] = _thawed(value)
        return out


@dataclasses.dataclass(frozen=True)
class TrackingFigures(_Record):
    """One controller on one reference: ``tracking[design][controller][reference]``."""

    mean_error_mm: float | None = None
    p95_error_mm: float | None = None
    measured_mean_error_mm: float | None = None
    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    deadline_misses: int | None = None
    bound_violations: int | None = None


@dataclasses.dataclass(frozen=True)
class ControllerSummary(_Record):
    """One controller on one design, over the references: ``overall[design][controller]``."""

    mean_error_mm: float | None = None
    p95_error_mm: float | None = None
    solve_ms_median: float | None = None
    paper_mean_error_mm: float | None = None
    median_error_mm: float | None = None
    worst_reference: str | None = None
    worst_error_mm: float | None = None


@dataclasses.dataclass(frozen=True)
class PredictionFigures(_Record):
    """Open-loop prediction of the held-out runs by one model: ``prediction[design][model]``."""

    optional: ClassVar[frozenset[str]] = frozenset({"mean_error_mm", "rmse_mm", "nmte_percent", "n_samples"})

    mean_error_mm: float | None = None
    rmse_mm: float | None = None
    nmte_percent: float | None = None
    n_samples: int | None = None
    controller: str | None = None
    n_trajectories: int | None = None


@dataclasses.dataclass(frozen=True)
class SpotPrediction(_Record):
    """The laser-spot figures with the tumour motion predicted from the tissue coil."""

    optional: ClassVar[frozenset[str]] = frozenset(
        {"mean_error_mm", "p95_error_mm", "max_error_mm", "hit_fraction", "series_file"}
    )

    mean_error_mm: float | None = None
    p95_error_mm: float | None = None
    max_error_mm: float | None = None
    hit_fraction: float | None = None
    series_file: str | None = None


@dataclasses.dataclass(frozen=True)
class LaserSpotFigures(_Record):
    """One controller's laser-spot task on one design: ``laser_spot[design][controller]``
    (``predicted`` None: no predicted-motion run, ``{}`` in the file)."""

    mean_error_mm: float | None = None
    p95_error_mm: float | None = None
    max_error_mm: float | None = None
    hit_fraction: float | None = None
    mode: str | None = None
    cost: str | None = None
    uncompensated_mean_error_mm: float | None = None
    uncompensated_p95_error_mm: float | None = None
    tip_mean_error_mm: float | None = None
    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    duration_s: float | None = None
    series_file: str | None = None
    settings: Mapping[str, Any] | None = None
    tumour_point_tissue_mm: list[float] | None = None
    predicted: SpotPrediction | None = None

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Self:
        values = dict(values)
        predicted = values.get("predicted")
        values["predicted"] = SpotPrediction.from_dict(predicted) if predicted else None
        return super().from_dict(values)

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out["predicted"] = self.predicted.to_dict() if self.predicted is not None else {}
        return out


@dataclasses.dataclass(frozen=True)
class StepTiming(_Record):
    """One controller's MPC step time pooled over every closed-loop step: ``timing[controller]``."""

    optional: ClassVar[frozenset[str]] = frozenset({"prepare_ms_median"})

    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    prepare_ms_median: float | None = None
    deadline_misses: int | None = None
    steps: int | None = None
    deadline_ms: float | None = None


@dataclasses.dataclass(frozen=True)
class Goal(_Record):
    """One of the issue's goals: ``goals[i]``."""

    optional: ClassVar[frozenset[str]] = frozenset({"runner_up"})

    goal: str = ""
    target_mm: float | None = None
    measured_mm: float | None = None
    met: bool = False
    runner_up: str | None = None


def _nested(values: Mapping[str, Any], depth: int, leaf: Callable[[Any], R]) -> dict[str, Any]:
    """``leaf`` applied at ``depth`` levels of mappings (keys kept in order)."""
    if depth == 1:
        return {k: leaf(v) for k, v in values.items()}
    return {k: _nested(v, depth - 1, leaf) for k, v in values.items()}


def _frozen(value: Any) -> Any:
    """A read-only view of plain JSON data: mappings as ``MappingProxyType``, lists as tuples."""
    if isinstance(value, Mapping):
        return types.MappingProxyType({k: _frozen(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_frozen(v) for v in value)
    return value


def _thawed(value: Any) -> Any:
    """Plain JSON data again (a fresh copy): dicts and lists; records by their ``to_dict``."""
    if isinstance(value, _Record):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {k: _thawed(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_thawed(v) for v in value]
    return value


#: results.json's typed blocks: key -> (record, levels of mappings above it)
_TYPED: dict[str, tuple[type[_Record], int]] = {
    "tracking": (TrackingFigures, 3),
    "overall": (ControllerSummary, 2),
    "prediction": (PredictionFigures, 2),
    "laser_spot": (LaserSpotFigures, 2),
    "timing": (StepTiming, 1),
}
#: the blocks carried as read (configuration, provenance, files, the optional summaries)
_PLAIN = ("config", "software", "models", "data", "run", "report", "ablation", "seeds")


def _empty() -> Any:
    return dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class ReproduceResults:
    """``results.json`` as the report receives it: the comparison blocks as records (empty when
    absent), the configuration, provenance and file blocks as read (``None``: absent)."""

    # in results.json's order
    ablation: Mapping[str, Any] | None = None
    schema_version: int | None = None
    config: Mapping[str, Any] | None = None
    software: Mapping[str, Any] | None = None
    tracking: Mapping[str, Mapping[str, Mapping[str, TrackingFigures]]] = _empty()
    overall: Mapping[str, Mapping[str, ControllerSummary]] = _empty()
    prediction: Mapping[str, Mapping[str, PredictionFigures]] = _empty()
    timing: Mapping[str, StepTiming] = _empty()
    laser_spot: Mapping[str, Mapping[str, LaserSpotFigures]] = _empty()
    models: Mapping[str, Any] | None = None
    data: Mapping[str, Any] | None = None
    goals: tuple[Goal, ...] = ()
    wall_time_s: float | None = None
    seeds: Mapping[str, Any] | None = None
    run: Mapping[str, Any] | None = None
    report: Mapping[str, Any] | None = None

    @classmethod
    def from_dict(cls, results: Mapping[str, Any]) -> ReproduceResults:
        """Parse results.json's content (a key outside the schema raises ValueError)."""
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(results) - set(fields))
        if unknown:
            raise ValueError(f"results have unknown key(s) {unknown}; expected keys among {fields}")
        plain = ("schema_version", "wall_time_s", *_PLAIN)
        values: dict[str, Any] = {k: _frozen(copy.deepcopy(results[k])) for k in plain if k in results}
        for key, (record, depth) in _TYPED.items():
            if key in results:
                values[key] = _frozen(_nested(results[key], depth, record.from_dict))
        if "goals" in results:
            values["goals"] = tuple(Goal.from_dict(g) for g in results["goals"])
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """The content of results.json (absent plain blocks left out)."""
        out: dict[str, Any] = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name in _TYPED:
                out[field.name] = _nested(value, _TYPED[field.name][1], lambda r: r.to_dict())
            elif field.name == "goals":
                out["goals"] = [g.to_dict() for g in value]
            elif value is not None:
                out[field.name] = _thawed(value)
        return out

    def section(self, name: str) -> Mapping[str, Any]:
        """A plain block (``config``, ``models``, ``data``, ...) or an empty mapping when absent."""
        if name not in _PLAIN:
            raise ValueError(f"`name` must be one of {list(_PLAIN)}; received {name!r}")
        value = getattr(self, name)
        return value if value is not None else {}


def as_results(results: ReproduceResults | Mapping[str, Any]) -> ReproduceResults:
    """``results`` as a :class:`ReproduceResults` (parsed with ``from_dict`` if it is a mapping)."""
    return results if isinstance(results, ReproduceResults) else ReproduceResults.from_dict(results)
