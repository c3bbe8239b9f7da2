"""Manipulator designs: TOML data files validated on load into frozen dataclasses.

A design file has the tables ``[geometry]``, ``[material]``, ``[stiffness]``, ``[damping]``,
``[payload]``, ``[mounting]``, ``[actuation]``, ``[sensor]``, ``[simulation]``, ``[tissue]`` and the
top-level keys ``name``, ``description``, ``calibration_notes``. Every key is checked: unknown keys
are rejected naming the key, wrong types or out-of-range values name the field, the expected and
the received value. Missing keys take the documented defaults (those of ``diamond_70A``).

Built-in designs live in ``ssmpc/testbed/designs/*.toml``; wherever a design name is accepted, a
path to a TOML file works too (:func:`resolve_design`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "DesignError",
    "Geometry",
    "Material",
    "Stiffness",
    "Damping",
    "Payload",
    "Mounting",
    "Actuation",
    "Sensor",
    "Simulation",
    "Tissue",
    "Design",
    "gent_youngs_modulus_mpa",
    "list_designs",
    "load_design",
    "resolve_design",
    "design_to_toml",
]


class DesignError(ValueError):
    """A design file or value is invalid."""


def gent_youngs_modulus_mpa(shore_a: float) -> float:
    """Young's modulus (MPa) from Shore A hardness by Gent's relation.

    ``E = 0.0981 (56 + 7.62336 S) / (0.137505 (254 - 2.54 S))``: 5.5 MPa at 70A, 20.8 MPa at 90A.
    """
    if isinstance(shore_a, bool) or not isinstance(shore_a, int | float) or not 0 < shore_a < 100:
        raise DesignError(f"`shore_a` must be a number in (0, 100); received {shore_a!r}")
    return 0.0981 * (56.0 + 7.62336 * shore_a) / (0.137505 * (254.0 - 2.54 * shore_a))


def _spec(
    default: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    choices: tuple = (),
    open_low: bool = False,
    length: int | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with validation metadata."""
    meta = {"low": low, "high": high, "choices": choices, "open_low": open_low, "length": length, "doc": doc}
    if isinstance(default, list | tuple):
        return dataclasses.field(default_factory=lambda: tuple(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check_number(where: str, value: Any, meta: dict, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DesignError(f"`{where}` must be a number ({kind.__name__}); received {value!r}")
    if kind is int and not isinstance(value, int):
        raise DesignError(f"`{where}` must be an integer; received {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        finite = False
    if not finite:
        raise DesignError(f"`{where}` must be finite; received {value!r}")
    low, high = meta.get("low"), meta.get("high")
    if low is not None and (value < low or (meta.get("open_low") and value == low)):
        op = ">" if meta.get("open_low") else ">="
        raise DesignError(f"`{where}` must be {op} {low}; received {value!r}")
    if high is not None and value > high:
        raise DesignError(f"`{where}` must be <= {high}; received {value!r}")
    return kind(value)


def _validated(cls: type, data: Any, where: str) -> Any:
    """Build the frozen dataclass ``cls`` from a mapping, validating every field."""
    if not isinstance(data, dict):
        raise DesignError(f"`{where}` must be a table; received {type(data).__name__} {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise DesignError(
            f"unknown key `{where}.{unknown[0]}` in design; allowed keys of [{where}] are {sorted(fields)}"
        )
    values = {}
    for name, value in data.items():
        field, full = fields[name], f"{where}.{name}"
        meta = dict(field.metadata)
        default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
        if meta.get("choices"):
            if value not in meta["choices"]:
                raise DesignError(f"`{full}` must be one of {list(meta['choices'])}; received {value!r}")
            values[name] = value
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise DesignError(f"`{full}` must be a string; received {value!r}")
            values[name] = value
        elif isinstance(default, tuple):
            if not isinstance(value, list | tuple) or (meta["length"] and len(value) != meta["length"]):
                raise DesignError(f"`{full}` must be a list of {meta['length']} numbers; received {value!r}")
            values[name] = tuple(_check_number(f"{full}[{i}]", v, meta, float) for i, v in enumerate(value))
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise DesignError(f"`{full}` must be true or false; received {value!r}")
            values[name] = value
        else:
            values[name] = _check_number(full, value, meta, type(default))
    return cls(**values)


def _to_dict(obj: Any) -> dict[str, Any]:
    out = {}
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        out[field.name] = list(value) if isinstance(value, tuple) else value
    return out


class _Section:
    """Mixin: ``to_dict`` / ``from_dict`` for a design table."""

    _table: str = ""

    def to_dict(self) -> dict[str, Any]:
        return _to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        return _validated(cls, data, cls._table)


@dataclasses.dataclass(frozen=True)
class Geometry(_Section):
    """Shape of the soft body (mm). Notches are spaced evenly over the bending length."""

    _table = "geometry"
    outer_diameter_mm: float = _spec(14.0, 1.0, 100.0, open_low=True)
    lumen_diameter_mm: float = _spec(8.4, 0.0, 99.0)
    bending_length_mm: float = _spec(94.0, 5.0, 1000.0)
    notch_count: int = _spec(13, 2, 60)
    notch_length_mm: float = _spec(1.2, 0.0, 20.0)
    notch_shape: str = _spec("diamond", choices=("diamond", "rectangular"))
    cable_hole_diameter_mm: float = _spec(1.2, 0.1, 10.0)
    cable_radius_mm: float = _spec(5.6, 0.1, 50.0, doc="radius of the four cable channels")
    cable_helix_deg: float = _spec(6.0, -90.0, 90.0, doc="total twist of the channels over the length")
    principal_axis_deg: float = _spec(4.0, -45.0, 45.0, doc="bending principal axes vs cable planes")
    cap_length_mm: float = _spec(8.0, 0.5, 100.0)
    cap_diameter_mm: float = _spec(14.0, 0.5, 100.0)
    feature_spacing_mm: float = _spec(1.0, 0.01, 50.0, doc="distance of the two tracked points")


@dataclasses.dataclass(frozen=True)
class Material(_Section):
    """Elastomer of the soft body. ``youngs_modulus_mpa = 0`` means Gent's relation from Shore A."""

    _table = "material"
    shore_a: float = _spec(70.0, 1.0, 99.0)
    youngs_modulus_mpa: float = _spec(0.0, 0.0, 1.0e4)
    poisson_ratio: float = _spec(0.49, 0.0, 0.5)
    density_kg_m3: float = _spec(1100.0, 100.0, 20000.0)

    @property
    def modulus_mpa(self) -> float:
        """The Young's modulus used: the given one, else Gent's relation."""
        return self.youngs_modulus_mpa or gent_youngs_modulus_mpa(self.shore_a)


@dataclasses.dataclass(frozen=True)
class Stiffness(_Section):
    """Effective stiffness of the notched body relative to a solid tube of the same section.

    ``factor_y`` scales the bending stiffness for tip motion along y, ``factor_z`` along z.
    Notch gaps close when a joint bends by ``closing_angle_deg``; the extra restoring moment is
    ``gain * k * theta * |theta / closing_angle| ** (exponent - 1)`` (hardening; rectangular notches
    close more abruptly: larger exponent).
    """

    _table = "stiffness"
    factor_y: float = _spec(0.165, 0.0, 10.0, open_low=True)
    factor_z: float = _spec(0.122, 0.0, 10.0, open_low=True)
    twist_factor: float = _spec(0.3, 0.0, 10.0, open_low=True)
    closing_angle_deg: float = _spec(5.0, 0.0, 90.0, open_low=True)
    stiffening_gain: float = _spec(0.5, 0.0, 100.0)
    stiffening_exponent: float = _spec(3.0, 1.0, 9.0)


@dataclasses.dataclass(frozen=True)
class Damping(_Section):
    """Stiffness-proportional joint damping (``c = time_constant * k``) and cable friction."""

    _table = "damping"
    bending_time_constant_s: float = _spec(0.012, 0.0, 10.0)
    twist_time_constant_s: float = _spec(0.004, 0.0, 10.0)
    cable_friction_n: float = _spec(0.001, 0.0, 100.0)


@dataclasses.dataclass(frozen=True)
class Payload(_Section):
    """Rigid top cap with fibre and sensor: mass and centre-of-mass offset from the axis (mm)."""

    _table = "payload"
    mass_g: float = _spec(12.0, 0.0, 10000.0)
    com_offset_mm: tuple[float, float] = _spec(
        (0.8, 0.3), -100.0, 100.0, length=2, doc="(y, z) offset in the cap"
    )


@dataclasses.dataclass(frozen=True)
class Mounting(_Section):
    """Gravity in the world frame (m/s^2); the manipulator's long axis is +x."""

    _table = "mounting"
    gravity_m_s2: tuple[float, float, float] = _spec((0.0, 0.0, -9.81), -100.0, 100.0, length=3)


@dataclasses.dataclass(frozen=True)
class Actuation(_Section):
    """Four cables in opposed pairs driven by lead screws under a tension loop."""

    _table = "actuation"
    pretension_n: float = _spec(0.3, 0.0, 1000.0)
    max_tension_n: float = _spec(1.5, 0.0, 1000.0, open_low=True)
    lag_s: float = _spec(0.03, 0.0, 10.0)
    rate_limit_n_per_s: float = _spec(30.0, 0.0, 1.0e6, open_low=True)
    load_cell_noise_n: float = _spec(0.005, 0.0, 100.0)


@dataclasses.dataclass(frozen=True)
class Sensor(_Section):
    """Simulated NDI Aurora electromagnetic tracker."""

    _table = "sensor"
    rate_hz: float = _spec(40.0, 1.0, 1000.0)
    latency_s: float = _spec(0.03, 0.0, 1.0)
    noise_mm: float = _spec(0.02, 0.0, 100.0)
    #: orientation noise per rotation axis (mrad); calibrated on the real decays' quaternion columns
    #: (:func:`ssmpc.analysis.orientation_noise_estimate_rad`: 0.134 mrad)
    orientation_noise_mrad: float = _spec(0.134, 0.0, 1000.0)
    dropout_probability: float = _spec(0.01, 0.0, 0.5)


@dataclasses.dataclass(frozen=True)
class Simulation(_Section):
    """MuJoCo options. RK4 is unstable with joint damping; implicitfast at dt <= 5e-4 s is accurate."""

    _table = "simulation"
    timestep_s: float = _spec(5.0e-4, 1.0e-5, 5.0e-4)
    integrator: str = _spec("implicitfast", choices=("implicitfast", "implicit", "Euler"))
    nonlinear_update_steps: int = _spec(5, 1, 100, doc="physics steps between stiffening updates")


@dataclasses.dataclass(frozen=True)
class Tissue(_Section):
    """Hook for the tissue model: a mocap box in front of the tip along +x."""

    _table = "tissue"
    standoff_mm: float = _spec(20.0, 0.0, 1000.0)
    size_mm: tuple[float, float, float] = _spec(
        (2.0, 60.0, 60.0), 0.0, 1000.0, open_low=True, length=3, doc="box (x, y, z) extent"
    )


_SECTIONS: dict[str, type] = {
    "geometry": Geometry,
    "material": Material,
    "stiffness": Stiffness,
    "damping": Damping,
    "payload": Payload,
    "mounting": Mounting,
    "actuation": Actuation,
    "sensor": Sensor,
    "simulation": Simulation,
    "tissue": Tissue,
}
_TOP_KEYS = ("name", "description", "calibration_notes")


@dataclasses.dataclass(frozen=True)
class Design:
    """A complete, validated manipulator design."""

    name: str
    description: str = ""
    calibration_notes: str = ""
    geometry: Geometry = dataclasses.field(default_factory=Geometry)
    material: Material = dataclasses.field(default_factory=Material)
    stiffness: Stiffness = dataclasses.field(default_factory=Stiffness)
    damping: Damping = dataclasses.field(default_factory=Damping)
    payload: Payload = dataclasses.field(default_factory=Payload)
    mounting: Mounting = dataclasses.field(default_factory=Mounting)
    actuation: Actuation = dataclasses.field(default_factory=Actuation)
    sensor: Sensor = dataclasses.field(default_factory=Sensor)
    simulation: Simulation = dataclasses.field(default_factory=Simulation)
    tissue: Tissue = dataclasses.field(default_factory=Tissue)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise DesignError(f"`name` must be a non-empty string; received {self.name!r}")
        g, a = self.geometry, self.actuation
        if g.lumen_diameter_mm >= g.outer_diameter_mm:
            raise DesignError(
                f"`geometry.lumen_diameter_mm` must be < outer_diameter_mm ({g.outer_diameter_mm}); "
                f"received {g.lumen_diameter_mm}"
            )
        wall_outer = g.outer_diameter_mm / 2 - g.cable_hole_diameter_mm / 2
        wall_inner = g.lumen_diameter_mm / 2 + g.cable_hole_diameter_mm / 2
        if not wall_inner <= g.cable_radius_mm <= wall_outer:
            raise DesignError(
                f"`geometry.cable_radius_mm` must put the {g.cable_hole_diameter_mm} mm holes inside "
                "the wall "
                f"({wall_inner:g} to {wall_outer:g} mm); received {g.cable_radius_mm}"
            )
        pitch = g.bending_length_mm / g.notch_count
        if g.notch_length_mm >= pitch:
            raise DesignError(
                f"`geometry.notch_length_mm` must be < the notch pitch {pitch:.3g} mm "
                f"(bending_length_mm / notch_count); received {g.notch_length_mm}"
            )
        if a.pretension_n >= a.max_tension_n:
            raise DesignError(
                f"`actuation.pretension_n` must be < max_tension_n ({a.max_tension_n}); "
                f"received {a.pretension_n}"
            )
        if self.sensor.latency_s > 0.5:
            raise DesignError(f"`sensor.latency_s` must be <= 0.5 s; received {self.sensor.latency_s}")

    # ------------------------------------------------------------ derived values
    @property
    def notch_pitch_mm(self) -> float:
        """Even notch spacing: bending length / notch count."""
        return self.geometry.bending_length_mm / self.geometry.notch_count

    @property
    def sample_period(self) -> float:
        return 1.0 / self.sensor.rate_hz

    # ----------------------------------------------------------- conversions
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _TOP_KEYS}
        for key in _SECTIONS:
            out[key] = getattr(self, key).to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Design:
        if not isinstance(data, dict):
            raise DesignError(f"a design must be a table; received {type(data).__name__}")
        unknown = sorted(set(data) - set(_SECTIONS) - set(_TOP_KEYS))
        if unknown:
            raise DesignError(
                f"unknown key `{unknown[0]}` in design; allowed are {sorted((*_TOP_KEYS, *_SECTIONS))}"
            )
        if "name" not in data:
            raise DesignError("design must have a top-level `name`; received none")
        for key in _TOP_KEYS:
            if key in data and not isinstance(data[key], str):
                raise DesignError(f"`{key}` must be a string; received {data[key]!r}")
        sections = {key: section.from_dict(data.get(key, {})) for key, section in _SECTIONS.items()}
        return cls(**{k: data[k] for k in _TOP_KEYS if k in data}, **sections)

    def replace(self, **sections: Any) -> Design:
        """A copy with tables replaced, e.g. ``design.replace(sensor={"noise_mm": 0})`` (merged)."""
        data = self.to_dict()
        for key, value in sections.items():
            if key in _SECTIONS and isinstance(value, dict):
                data[key] = dict(data[key], **value)
            else:
                data[key] = value
        return Design.from_dict(data)


def _designs_dir() -> Path:
    return Path(str(resources.files("ssmpc.testbed") / "designs"))


def list_designs() -> dict[str, Path]:
    """Built-in design names -> their TOML files."""
    return {path.stem: path for path in sorted(_designs_dir().glob("*.toml"))}


def load_design(path: str | os.PathLike[str]) -> Design:
    """Read and validate a design TOML file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"design file not found: {path}")
    if path.is_dir():
        raise DesignError(f"{path}: is a directory, not a design TOML file")
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise DesignError(f"{path}: not valid TOML ({error})") from error
    try:
        return Design.from_dict(data)
    except DesignError as error:
        raise DesignError(f"{path}: {error}") from error


def resolve_design(design: Design | str | os.PathLike[str]) -> Design:
    """A :class:`Design` from a design, a built-in name or a path to a TOML file."""
    if isinstance(design, Design):
        return design
    if not isinstance(design, str | os.PathLike):
        raise TypeError(f"`design` must be a Design, a name or a path; received {type(design).__name__}")
    builtin = list_designs()
    if isinstance(design, str) and design in builtin:
        return load_design(builtin[design])
    path = Path(design)
    if path.suffix.lower() == ".toml" or path.is_file():
        return load_design(path)
    raise DesignError(
        f"unknown design {str(design)!r}; built-in designs are {sorted(builtin)} (or give a .toml path)"
    )


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        if "\n" in value:
            return '"""\n' + value.replace("\\", "\\\\").replace('"""', '\\"""') + '"""'
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def design_to_toml(design: Design) -> str:
    """The design as TOML text (round-trips through :func:`load_design`)."""
    data = design.to_dict()
    lines = [f"{key} = {_toml_value(data[key])}" for key in _TOP_KEYS]
    for key in _SECTIONS:
        lines += ["", f"[{key}]"]
        lines += [f"{name} = {_toml_value(value)}" for name, value in data[key].items()]
    return "\n".join(lines) + "\n"
