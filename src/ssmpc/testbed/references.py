"""Periodic 3D reference trajectories for the tip that mimic tumour motion.

Each reference is recorded from the plant itself, driven open loop by periodic cable tensions,
so it lies in the manipulator's own workspace (reachable). The tension pattern traces a circle
or a figure-8 in the (y, z) differential-tension plane; its phase advances with a
respiration-like timing after Lujan's ``cos^(2n)`` breathing model: the speed along the path is
``eps + 1 - cos^(2n)(pi tau)`` over a period (``tau = t / T``), slow at end-exhale.
The stored measurements are the noise-free tip points, the inputs the tensions.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from ssmpc.datasets import Trajectory, read_trajectories
from ssmpc.testbed.design import Design, design_to_toml, resolve_design

__all__ = [
    "REFERENCE_NAMES",
    "ReferenceSpec",
    "reference_spec",
    "lujan_phase",
    "path_direction",
    "reference_tensions",
    "generate_reference",
    "load_reference",
]

REFERENCE_NAMES = ("circle_2s", "circle_4s", "circle_8s", "figure8_2s", "figure8_4s", "figure8_8s")


@dataclasses.dataclass(frozen=True)
class ReferenceSpec:
    """A periodic reference: shape, period, tension amplitude, Lujan exponent and length."""

    name: str
    shape: str  # "circle" | "figure8"
    period_s: float
    amplitude: float = 0.35  # fraction of the tension range (max - pretension)
    bias: float = 0.15  # common-mode tension on every cable, fraction of the range
    lujan_n: int = 2
    lead_in_periods: float = 1.0
    periods: float = 2.5

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def reference_spec(name: str) -> ReferenceSpec:
    """The spec of a named reference (``circle_2s`` ... ``figure8_8s``)."""
    if name not in REFERENCE_NAMES:
        raise ValueError(
            f"unknown reference {name!r}; expected one of {list(REFERENCE_NAMES)} or a file path"
        )
    shape, period = name.split("_")
    return ReferenceSpec(name=name, shape=shape, period_s=float(period.rstrip("s")))


def lujan_phase(time: np.ndarray, period: float, n: int = 2, eps: float = 0.35) -> np.ndarray:
    """Phase (rad, increasing 2 pi per period) with Lujan-like respiratory timing."""
    tau = np.asarray(time, dtype=float) / period
    grid = np.linspace(0.0, 1.0, 2001)
    speed = eps + 1.0 - np.cos(np.pi * grid) ** (2 * n)
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(grid))])
    cumulative /= cumulative[-1]
    whole = np.floor(tau)
    return 2.0 * np.pi * (whole + np.interp(tau - whole, grid, cumulative))


def path_direction(spec: ReferenceSpec, time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (y, z) differential pull of ``spec``'s shape over ``time``, each in [-1, 1]."""
    theta = lujan_phase(time, spec.period_s, spec.lujan_n)
    if spec.shape == "circle":
        return np.cos(theta), np.sin(theta)
    if spec.shape == "figure8":
        return np.sin(theta), 0.5 * np.sin(2.0 * theta)
    raise ValueError(f"`shape` must be 'circle' or 'figure8'; received {spec.shape!r}")


def reference_tensions(spec: ReferenceSpec, time: np.ndarray, design: Design) -> np.ndarray:
    """(samples, 4) cable tensions tracing ``spec`` over ``time``."""
    act = design.actuation
    span = act.max_tension_n - act.pretension_n
    dy, dz = path_direction(spec, time)
    amp = spec.amplitude * span
    base = act.pretension_n + spec.bias * span
    tensions = np.column_stack(
        [
            base + amp * np.maximum(dy, 0),
            base + amp * np.maximum(-dy, 0),
            base + amp * np.maximum(dz, 0),
            base + amp * np.maximum(-dz, 0),
        ]
    )
    return np.clip(tensions, act.pretension_n, act.max_tension_n)


def generate_reference(spec: ReferenceSpec | str, design: Design | str, seed: int = 0) -> Trajectory:
    """Record a reference from the plant driven open loop by :func:`reference_tensions`."""
    from ssmpc.testbed.plant import TestbedPlant

    spec = reference_spec(spec) if isinstance(spec, str) else spec
    design = resolve_design(design)
    plant = TestbedPlant(design, seed=seed, sensor_noise_mm=0.0, dropout_probability=0.0)
    period = plant.sample_period
    lead = int(round(spec.lead_in_periods * spec.period_s / period))
    count = int(round(spec.periods * spec.period_s / period))
    # Ramp the tensions in over the lead-in so the start is smooth.
    lead_time = np.arange(lead) * period
    ramp = np.clip(lead_time / max(lead_time[-1] if lead else 1.0, 1e-9), 0, 1) if lead else np.zeros(0)
    rest = plant.input_lower
    for k in range(lead):
        target = reference_tensions(spec, np.array([lead_time[k]]), design)[0]
        plant.step(rest + ramp[k] * (target - rest))
    time = np.arange(count) * period
    tensions = reference_tensions(spec, time + lead * period, design)
    truth = np.empty((count, 6))
    for k in range(count):
        truth[k] = plant.true_measurement()
        plant.step(tensions[k])
    return Trajectory(
        time=time,
        measurements=truth,
        inputs=tensions,
        measurement_names=plant.measurement_names,
        input_names=plant.input_names,
        units={**{n: "mm" for n in plant.measurement_names}, **{n: "N" for n in plant.input_names}},
        metadata={
            "kind": "reference",
            "name": spec.name,
            "shape": spec.shape,
            "period_s": spec.period_s,
            "waveform": f"lujan cos^{2 * spec.lujan_n}",
            "periods": spec.periods,
            "spec": spec.to_dict(),
            "design": design.name,
            "seed": int(seed),
            "sample_rate_hz": 1.0 / period,
            "truth": True,
        },
    )


@lru_cache(maxsize=32)
def _cached(name: str, design_toml: str, seed: int) -> Trajectory:
    import tomllib

    return generate_reference(name, Design.from_dict(tomllib.loads(design_toml)), seed)


def load_reference(
    name_or_path: str | os.PathLike[str],
    design: Design | str = "diamond_70A",
    seed: int = 0,
    name: str | None = None,
) -> Trajectory:
    """A reference trajectory: a name (generated from ``design``) or a dataset file path.

    A file holding several trajectories (e.g. ``references.h5``) needs ``name`` (or
    ``PATH::NAME``) to pick one by its ``metadata['name']``.
    """
    text = os.fspath(name_or_path)
    if text in REFERENCE_NAMES:
        return _cached(text, design_to_toml(resolve_design(design)), int(seed))
    if "::" in text and name is None:
        text, name = text.rsplit("::", 1)
    path = Path(text)
    if not path.exists():
        raise ValueError(
            f"reference {text!r} is neither a name ({', '.join(REFERENCE_NAMES)}) nor an existing file"
        )
    trajectories = read_trajectories(path)
    names = [str(t.metadata.get("name", i)) for i, t in enumerate(trajectories)]
    if name is not None:
        if name not in names:
            raise ValueError(f"{path}: no reference named {name!r}; it holds {names}")
        return trajectories[names.index(name)]
    if len(trajectories) != 1:
        raise ValueError(
            f"{path}: holds {len(trajectories)} trajectories {names}; pass `name` (or PATH::NAME)"
        )
    return trajectories[0]


def reference_names(trajectories: Sequence[Trajectory]) -> list[str]:
    """The metadata names of some reference trajectories."""
    return [str(t.metadata.get("name", "")) for t in trajectories]
