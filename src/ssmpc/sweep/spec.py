"""Sweep specifications: a base design, the parameters to vary, how to sample them, what to run.

A spec is a TOML or JSON file::

    name = "diamond70_population"
    base_design = "diamond_70A"          # built-in name or a TOML path (relative to the spec file)
    samples = 50                          # random points; omit it for the full grid of `values`
    seed = 0                              # sampling seed: point i depends only on (seed, i)
    seeds = [0]                           # testbed seeds; every design point runs once per seed
    controllers = ["SSM-MPC", "LK-MPC", "CC-MPC"]
    references = ["circle_2s"]

    [parameters]
    "material.shore_a" = {low = 60.0, high = 80.0}
    "payload.mass_g" = {low = 6.0, high = 20.0, log = true}
    "geometry.notch_shape" = {values = ["diamond", "rectangular"]}
    "reference.amplitude" = {low = 0.25, high = 0.45}

    [point]                               # optional: less than the reproduce's procedure
    protocol_quick = true                 # (the default is the reproduce's: full protocols,
    duration_s = 5.0                      #  three periods, the shared grid, 6 s tuning runs)
    tuning_duration_s = 3.0
    grid = {horizon = [10], r_weight = [0.3, 1.0]}

Parameter paths are ``<design table>.<field>`` (see :mod:`ssmpc.testbed.design`) or one of
:data:`EXTRA_KNOBS`. Every range end and listed value is checked against the base design when
the spec is built, so errors name the parameter before any work starts.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.closed_loop.tuning import DEFAULT_GRID, TUNING_DURATION_S

__all__ = [
    "EXTRA_KNOBS",
    "QUICK_POINT_GRID",
    "Parameter",
    "PointSettings",
    "SweepSpec",
    "load_spec",
    "design_parameter_kind",
]

#: Parameters that are not design fields: name -> (low, high) of the allowed values.
EXTRA_KNOBS: dict[str, tuple[float, float]] = {
    "reference.amplitude": (0.0, 1.0),  # fraction of the tension range, (0, 1]
}
#: A small tuning grid for quick sweeps (two settings), for specs that ask for it in ``[point]``.
QUICK_POINT_GRID: dict[str, tuple[Any, ...]] = {"horizon": (10,), "r_weight": (0.3, 1.0)}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def design_parameter_kind(path: str) -> type:
    """The value type (float, int or str) of a design-field path like ``material.shore_a``."""
    from ssmpc.testbed.design import Design

    if not isinstance(path, str) or path.count(".") != 1:
        raise ValueError(f"parameter path must be '<table>.<field>'; received {path!r}")
    if path in EXTRA_KNOBS:
        return float
    section, field = path.split(".")
    defaults = Design(name="defaults")
    tables = [
        f.name
        for f in dataclasses.fields(Design)
        if f.name not in ("name", "description", "calibration_notes")
    ]
    if section not in tables:
        raise ValueError(
            f"parameter {path!r}: unknown table `{section}`; expected one of {tables} or {list(EXTRA_KNOBS)}"
        )
    table = getattr(defaults, section)
    names = [f.name for f in dataclasses.fields(table)]
    if field not in names:
        raise ValueError(
            f"parameter {path!r}: unknown field `{field}` of [{section}]; expected one of {names}"
        )
    default = getattr(table, field)
    if isinstance(default, bool) or isinstance(default, tuple):
        raise ValueError(
            f"parameter {path!r}: only number and choice fields can be varied; received a "
            f"{type(default).__name__} field"
        )
    return type(default)


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One varied parameter: a range ``low``..``high`` (random sampling) or a list of ``values``.

    ``log = true`` samples a range log-uniformly (``low > 0``). Integer fields sample integers in
    ``[low, high]``; text fields (e.g. ``geometry.notch_shape``) take ``values`` only.
    """

    path: str
    low: float | None = None
    high: float | None = None
    values: tuple[Any, ...] | None = None
    log: bool = False

    def __post_init__(self) -> None:
        kind = design_parameter_kind(self.path)
        where = f"parameters.{self.path}"
        if self.values is not None:
            if self.low is not None or self.high is not None:
                raise ValueError(f"`{where}` takes either `values` or `low`/`high`; received both")
            if (
                isinstance(self.values, str | bytes)
                or not isinstance(self.values, Sequence)
                or not self.values
            ):
                raise ValueError(f"`{where}.values` must be a non-empty list; received {self.values!r}")
            values = tuple(self.values)
            for value in values:
                ok = isinstance(value, str) if kind is str else _is_number(value)
                if kind is int and ok and float(value) != int(value):
                    ok = False
                if not ok:
                    raise ValueError(f"`{where}.values` must hold {kind.__name__} values; received {value!r}")
            if len(set(values)) != len(values):
                raise ValueError(f"`{where}.values` must not repeat a value; received {list(values)}")
            values = tuple(int(v) for v in values) if kind is int else values
            values = tuple(float(v) for v in values) if kind is float else values
            object.__setattr__(self, "values", values)
            if self.log:
                raise ValueError(f"`{where}.log` applies to ranges only; received log = true with `values`")
        else:
            if kind is str:
                raise ValueError(f"`{where}` is a text field: give `values = [...]`; received a range")
            for name in ("low", "high"):
                value = getattr(self, name)
                if not _is_number(value):
                    raise ValueError(f"`{where}.{name}` must be a finite number; received {value!r}")
                if kind is int and float(value) != int(value):
                    raise ValueError(f"`{where}.{name}` must be an integer; received {value!r}")
            if not self.low < self.high:
                raise ValueError(
                    f"`{where}` must have low < high; received low={self.low!r}, high={self.high!r}"
                )
            if not isinstance(self.log, bool):
                raise ValueError(f"`{where}.log` must be true or false; received {self.log!r}")
            if self.log and self.low <= 0:
                raise ValueError(f"`{where}.low` must be > 0 with log = true; received {self.low!r}")
            convert = int if kind is int else float
            object.__setattr__(self, "low", convert(self.low))
            object.__setattr__(self, "high", convert(self.high))
        if self.path in EXTRA_KNOBS:
            lo, hi = EXTRA_KNOBS[self.path]
            for value in self.endpoints():
                if not lo < value <= hi:
                    raise ValueError(f"`{where}` values must be in ({lo}, {hi}]; received {value!r}")

    @property
    def kind(self) -> type:
        return design_parameter_kind(self.path)

    @property
    def is_design(self) -> bool:
        return self.path not in EXTRA_KNOBS

    def endpoints(self) -> tuple[Any, ...]:
        """The listed values, or the two range ends (what validation tries on the base design)."""
        return tuple(self.values) if self.values is not None else (self.low, self.high)

    def draw(self, rng: np.random.Generator) -> Any:
        """One random value (uniform over the range or the listed values)."""
        if self.values is not None:
            return self.values[int(rng.integers(len(self.values)))]
        if self.kind is int:
            return int(rng.integers(self.low, self.high + 1))
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def to_dict(self) -> dict[str, Any]:
        if self.values is not None:
            return {"values": list(self.values)}
        return {"low": self.low, "high": self.high, **({"log": True} if self.log else {})}

    @classmethod
    def from_dict(cls, path: str, data: Any) -> Parameter:
        if isinstance(data, list | tuple):
            return cls(path, values=tuple(data))
        if not isinstance(data, Mapping):
            raise ValueError(
                f"`parameters.{path}` must be a table {{low, high}} or {{values = [...]}}; received {data!r}"
            )
        unknown = sorted(set(data) - {"low", "high", "values", "log"})
        if unknown:
            raise ValueError(
                f"unknown key `parameters.{path}.{unknown[0]}`; "
                "expected some of ['high', 'log', 'low', 'values']"
            )
        values = data.get("values")
        return cls(
            path,
            data.get("low"),
            data.get("high"),
            None if values is None else values,
            data.get("log", False),
        )


def _positive(where: str, value: Any, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if not _is_number(value) or value <= 0:
        raise ValueError(f"`{where}` must be a positive number of seconds; received {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class PointSettings:
    """What one point runs: data protocol size, closed-loop and tuning durations, tuning grid.

    The defaults are the reproduce's procedure (full data protocols, three periods per reference,
    the shared tuning grid and duration), so a sweep point is judged like a shipped design; a
    spec can ask for less in its ``[point]`` table (e.g. ``protocol_quick = true`` and
    :data:`QUICK_POINT_GRID`) when many points matter more than the procedure.
    """

    protocol_quick: bool = False
    duration_s: float | None = None
    tuning_duration_s: float = TUNING_DURATION_S
    grid: Mapping[str, tuple[Any, ...]] = dataclasses.field(
        default_factory=lambda: {k: tuple(v) for k, v in DEFAULT_GRID.items()}
    )

    def __post_init__(self) -> None:
        from ssmpc.closed_loop.tuning import settings_grid

        if not isinstance(self.protocol_quick, bool):
            raise ValueError(
                f"`point.protocol_quick` must be true or false; received {self.protocol_quick!r}"
            )
        object.__setattr__(self, "duration_s", _positive("point.duration_s", self.duration_s, True))
        object.__setattr__(
            self, "tuning_duration_s", _positive("point.tuning_duration_s", self.tuning_duration_s)
        )
        if not isinstance(self.grid, Mapping) or not self.grid:
            raise ValueError(
                f"`point.grid` must map setting names to lists of values; received {self.grid!r}"
            )
        def values(v: Any) -> tuple[Any, ...]:  # JSON gives lists: tuples all the way down
            items = v if isinstance(v, list | tuple) else (v,)
            return tuple(tuple(x) if isinstance(x, list | tuple) else x for x in items)

        grid = {str(k): values(v) for k, v in self.grid.items()}
        try:
            settings_grid(grid)
        except (ValueError, TypeError) as error:
            raise ValueError(f"`point.grid`: {error}") from error
        object.__setattr__(self, "grid", grid)

    def to_dict(self) -> dict[str, Any]:
        return {
            "protocol_quick": self.protocol_quick,
            "duration_s": self.duration_s,
            "tuning_duration_s": self.tuning_duration_s,
            "grid": {k: list(v) for k, v in self.grid.items()},
        }

    @classmethod
    def from_dict(cls, data: Any) -> PointSettings:
        if not isinstance(data, Mapping):
            raise ValueError(f"`point` must be a table; received {data!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown key `point.{unknown[0]}`; expected some of {sorted(known)}")
        return cls(**dict(data))


def _names(where: str, value: Any, allowed: Sequence[str]) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or not value:
        raise ValueError(f"`{where}` must be a non-empty list of names; received {value!r}")
    for item in value:
        if item not in allowed:
            raise ValueError(f"`{where}` must be some of {list(allowed)}; received {item!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"`{where}` must not repeat a name; received {list(value)}")
    return tuple(value)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: see the module docstring for the file format."""

    parameters: tuple[Parameter, ...]
    base_design: str = "diamond_70A"
    name: str = "sweep"
    samples: int | None = None
    seed: int = 0
    seeds: tuple[int, ...] = (0,)
    controllers: tuple[str, ...] = ("SSM-MPC", "LK-MPC", "CC-MPC")
    references: tuple[str, ...] = ("circle_2s",)
    point: PointSettings = dataclasses.field(default_factory=PointSettings)

    def __post_init__(self) -> None:
        from ssmpc.results.comparison import CONTROLLERS
        from ssmpc.testbed import REFERENCE_NAMES, resolve_design
        from ssmpc.testbed.design import DesignError

        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"`name` must be a non-empty string; received {self.name!r}")
        if not isinstance(self.base_design, str | os.PathLike):
            raise ValueError(
                f"`base_design` must be a design name or TOML path; received {self.base_design!r}"
            )
        try:
            base = resolve_design(self.base_design)
        except (DesignError, FileNotFoundError, TypeError) as error:
            raise ValueError(f"`base_design`: {error}") from error
        object.__setattr__(self, "base_design", os.fspath(self.base_design))
        params = tuple(self.parameters) if isinstance(self.parameters, Sequence) else ()
        if not params or not all(isinstance(p, Parameter) for p in params):
            raise ValueError(
                f"`parameters` must name at least one parameter to vary; received {self.parameters!r}"
            )
        paths = [p.path for p in params]
        if len(set(paths)) != len(paths):
            raise ValueError(f"`parameters` must not repeat a path; received {paths}")
        object.__setattr__(self, "parameters", params)
        for parameter in params:
            if not parameter.is_design:
                continue
            section, field = parameter.path.split(".")
            for value in parameter.endpoints():
                try:
                    base.replace(**{section: {field: value}})
                except DesignError as error:
                    raise ValueError(
                        f"`parameters.{parameter.path}` = {value!r} is not valid for {base.name}: {error}"
                    ) from error
        if self.samples is None:
            ranged = [p.path for p in params if p.values is None]
            if ranged:
                raise ValueError(
                    f"`samples` is required for ranges (random sampling); received none, and {ranged} "
                    "have low/high (a grid needs `values` for every parameter)"
                )
        elif isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 1:
            raise ValueError(f"`samples` must be an integer >= 1; received {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"`seed` must be an integer >= 0; received {self.seed!r}")
        seeds = self.seeds
        if isinstance(seeds, int | str) or not isinstance(seeds, Sequence) or not seeds:
            raise ValueError(f"`seeds` must be a non-empty list of integers >= 0; received {seeds!r}")
        for value in seeds:
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"`seeds` must hold integers >= 0; received {value!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"`seeds` must not repeat a seed; received {list(seeds)}")
        object.__setattr__(self, "seeds", tuple(seeds))
        object.__setattr__(self, "controllers", _names("controllers", self.controllers, tuple(CONTROLLERS)))
        object.__setattr__(self, "references", _names("references", self.references, REFERENCE_NAMES))
        if not isinstance(self.point, PointSettings):
            raise ValueError(f"`point` must be PointSettings; received {type(self.point).__name__}")

    @property
    def design_points(self) -> int:
        """Number of design points (samples, or the grid size); runs = design_points x len(seeds)."""
        if self.samples is not None:
            return self.samples
        return math.prod(len(p.values) for p in self.parameters)

    def point_values(self) -> list[dict[str, Any]]:
        """The parameter values of every design point, deterministic for ``seed``.

        Random sampling draws point ``i`` from ``SeedSequence([seed, i])`` alone, so a larger
        ``samples`` keeps the first points (and a resumed sweep finds them in DIR).
        """
        if self.samples is None:
            combos = itertools.product(*(p.values for p in self.parameters))
            return [dict(zip([p.path for p in self.parameters], combo, strict=True)) for combo in combos]
        out = []
        for index in range(self.samples):
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, index]))
            out.append({p.path: p.draw(rng) for p in self.parameters})
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "base_design": self.base_design,
            "samples": self.samples,
            "seed": self.seed,
            "seeds": list(self.seeds),
            "controllers": list(self.controllers),
            "references": list(self.references),
            "parameters": {p.path: p.to_dict() for p in self.parameters},
            "point": self.point.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Any, root: str | os.PathLike[str] | None = None) -> SweepSpec:
        """Build from a mapping (a parsed file); ``root`` resolves a relative ``base_design`` path."""
        if not isinstance(data, Mapping):
            raise ValueError(f"a sweep spec must be a table; received {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown key `{unknown[0]}` in sweep spec; expected some of {sorted(known)}")
        if "parameters" not in data:
            raise ValueError("sweep spec must have a [parameters] table; received none")
        params = data["parameters"]
        if not isinstance(params, Mapping):
            raise ValueError(f"`parameters` must be a table of parameter paths; received {params!r}")
        values: dict[str, Any] = {k: v for k, v in data.items() if k not in ("parameters", "point")}
        values["parameters"] = tuple(Parameter.from_dict(path, item) for path, item in params.items())
        if "point" in data:
            values["point"] = PointSettings.from_dict(data["point"])
        for key in ("seeds", "controllers", "references"):
            if isinstance(values.get(key), list):
                values[key] = tuple(values[key])
        base = values.get("base_design")
        if root is not None and isinstance(base, str) and base.lower().endswith(".toml"):
            candidate = Path(root) / base
            if not Path(base).is_absolute() and candidate.exists():
                values["base_design"] = str(candidate)
        return cls(**values)


def load_spec(path: str | os.PathLike[str]) -> SweepSpec:
    """Read and validate a sweep spec file (``.toml`` or ``.json``); errors name the file and field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep spec not found: {path}")
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(path.read_text(encoding="utf-8"))
        elif path.suffix.lower() == ".toml":
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        else:
            raise ValueError(f"{path}: a sweep spec must be a .toml or .json file; received {path.suffix!r}")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not valid {path.suffix[1:].upper()} ({error})") from error
    try:
        return SweepSpec.from_dict(data, root=path.parent)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error
