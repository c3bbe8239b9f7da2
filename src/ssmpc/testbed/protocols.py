"""Data protocols of the paper (Steps 1 and 3), deterministic for a seed.

(a) :func:`collect_decays`: free decays from distinct initial deflections. By default
    (``decay_release="hand"``, like the real rig, whose tip was deflected by hand) a constant push on
    the tip cap deflects it, the tip is steadied, the push is let go at once and the record starts
    with the first tracker frame taken after the release (the tracker's latency later);
    ``"cables"`` pulls the cables instead and releases them to pretension (the lead screws then take
    60-70 ms to let go, so the records start with a release transient that is not a free decay).
(b) :func:`collect_forced`: forced runs under smooth periodic (multisine) and smooth random
    tensions at several amplitudes, for regressing the control matrix.
(c) :func:`collect_references`: the periodic reference trajectories of
    :mod:`ssmpc.testbed.references`.

Decays and forced runs store what the tracker reports (noise, latency, dropped frames as NaN,
40 Hz); inputs are the commanded tensions held from each sample to the next. References store
the noise-free tip points. :func:`collect_all` writes ``decays.h5``, ``forced.h5``,
``references.h5`` and ``design.toml`` (the resolved design) into a directory.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time as _time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ssmpc.datasets import Trajectory, atomic_path, write_trajectories
from ssmpc.testbed.design import Design, design_to_toml, resolve_design
from ssmpc.testbed.plant import TestbedPlant
from ssmpc.testbed.references import REFERENCE_NAMES, generate_reference

__all__ = [
    "ProtocolConfig",
    "decay_tensions",
    "decay_pushes",
    "collect_decays",
    "collect_forced",
    "collect_references",
    "collect_all",
    "multisine",
    "smooth_random",
    "plot_dataset",
]


DECAY_RELEASES = ("hand", "cables")


@dataclasses.dataclass(frozen=True)
class ProtocolConfig:
    """Sizes of the protocols (``quick()`` gives the CI sizes)."""

    n_decays: int = 18
    decay_duration_s: float = 2.5
    hold_s: float = 0.8
    decay_fraction: tuple[float, float] = (0.15, 0.6)  # of the tension range: ~3-11 mm deflections
    #: "hand" (push the tip, let go at once, like the real rig) or "cables" (pull, release to pretension)
    decay_release: str = "hand"
    #: nominal deflections of the hand-held tip (mm; from the tip's stiffness under a small probe
    #: push, so the notch stiffening makes them ~15 % smaller): the first recorded samples are then
    #: 6-12.5 mm from rest on diamond_70A, like the real records (6.0-12.5 mm)
    decay_deflection_mm: tuple[float, float] = (7.5, 15.0)
    n_forced: int = 8
    forced_duration_s: float = 15.0
    forced_amplitudes: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    forced_bandwidth_hz: float = 2.0
    #: independent co-contraction of each opposed pair in the forced runs, as a fraction of the
    #: tension range (0: only the shared common mode, so a pair's sum follows its difference;
    #: measured on diamond_70A, 0.3 lowered SSM-MPC and LK-MPC tracking errors by 15-55 %)
    forced_co_contraction: float = 0.3
    references: tuple[str, ...] = REFERENCE_NAMES
    reference_periods: float = 2.5
    reference_lead_in: float = 1.0

    def __post_init__(self) -> None:
        for name in ("n_decays", "n_forced"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"`{name}` must be a non-negative integer; received {value!r}")
        for name in (
            "decay_duration_s",
            "hold_s",
            "forced_duration_s",
            "forced_bandwidth_hz",
            "reference_periods",
            "reference_lead_in",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"`{name}` must be a positive number; received {value!r}")
        if not (
            isinstance(self.forced_co_contraction, int | float) and 0 <= self.forced_co_contraction <= 1
        ):
            raise ValueError(
                f"`forced_co_contraction` must be a number in [0, 1]; received {self.forced_co_contraction!r}"
            )
        low, high = self.decay_fraction
        if not 0 < low <= high <= 1:
            raise ValueError(
                f"`decay_fraction` must satisfy 0 < low <= high <= 1; received {self.decay_fraction}"
            )
        if self.decay_release not in DECAY_RELEASES:
            raise ValueError(
                f"`decay_release` must be one of {list(DECAY_RELEASES)}; received {self.decay_release!r}"
            )
        low_mm, high_mm = self.decay_deflection_mm
        if not 0 < low_mm <= high_mm:
            raise ValueError(
                f"`decay_deflection_mm` must satisfy 0 < low <= high; received {self.decay_deflection_mm}"
            )
        unknown = [r for r in self.references if r not in REFERENCE_NAMES]
        if unknown:
            raise ValueError(f"`references` must be names in {list(REFERENCE_NAMES)}; received {unknown}")

    @classmethod
    def quick(cls) -> ProtocolConfig:
        return cls(
            n_decays=4,
            decay_duration_s=2.0,
            n_forced=2,
            forced_duration_s=5.0,
            forced_amplitudes=(0.5, 1.0),
            reference_periods=1.0,
            reference_lead_in=0.25,
        )

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def _units(plant: TestbedPlant) -> dict[str, str]:
    return {**{n: "mm" for n in plant.measurement_names}, **{n: "N" for n in plant.input_names}}


def _pair_tensions(
    plant: TestbedPlant, dy: np.ndarray, dz: np.ndarray, common: np.ndarray | float = 0.0
) -> np.ndarray:
    """Tensions from differential pulls ``dy, dz`` (N) and a common-mode part (N)."""
    dy, dz = np.atleast_1d(dy), np.atleast_1d(dz)
    base = plant.input_lower[0] + np.asarray(common) + 0 * dy
    out = np.column_stack(
        [
            base + np.maximum(dy, 0),
            base + np.maximum(-dy, 0),
            base + np.maximum(dz, 0),
            base + np.maximum(-dz, 0),
        ]
    )
    return np.clip(out, plant.input_lower, plant.input_upper)


def decay_tensions(
    design: Design | str, n: int = 18, seed: int = 0, fraction: tuple[float, float] = (0.15, 0.6)
) -> np.ndarray:
    """(n, 4) distinct hold tensions: directions spread over 360 deg, magnitudes over ``fraction``."""
    design = resolve_design(design)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    span = design.actuation.max_tension_n - design.actuation.pretension_n
    k = np.arange(n)
    angle = 2 * np.pi * k / max(n, 1) + rng.uniform(-0.15, 0.15, n)
    levels = (k * 7) % max(n, 1) / max(n - 1, 1)
    magnitude = span * (fraction[0] + (fraction[1] - fraction[0]) * levels)
    pre = design.actuation.pretension_n
    dy, dz = magnitude * np.cos(angle), magnitude * np.sin(angle)
    out = np.column_stack(
        [pre + np.maximum(dy, 0), pre + np.maximum(-dy, 0), pre + np.maximum(dz, 0), pre + np.maximum(-dz, 0)]
    )
    return np.clip(out, pre, design.actuation.max_tension_n)


def _record(plant: TestbedPlant, commands: np.ndarray, first: np.ndarray) -> np.ndarray:
    rows = [first]
    for command in commands[:-1]:
        rows.append(plant.step(command))
    plant.step(commands[-1])
    return np.array(rows)


def decay_pushes(
    plant: TestbedPlant, n: int = 18, seed: int = 0, deflection_mm: tuple[float, float] = (7.5, 15.0)
) -> np.ndarray:
    """(n, 3) distinct tip pushes (N): transverse directions over 360 deg, sized for ``deflection_mm``.

    The size comes from the tip's transverse stiffness, measured once with a small probe push
    (linear estimate: the notch-closing stiffening makes large deflections somewhat smaller).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3]))
    plant.reset()
    rest = plant.true_measurement()[:3]
    probe = 0.01
    plant.push_tip(np.array([0.0, probe, 0.0]))
    plant.settle(plant.input_lower, 0.5, damping_scale=8.0)
    plant.settle(plant.input_lower, 0.3)
    deflection = float(np.linalg.norm(plant.true_measurement()[:3] - rest))
    plant.reset()
    newton_per_mm = probe / max(deflection, 1e-6)
    k = np.arange(n)
    angle = 2 * np.pi * k / max(n, 1) + rng.uniform(-0.15, 0.15, n)
    levels = (k * 7) % max(n, 1) / max(n - 1, 1)
    size = newton_per_mm * (deflection_mm[0] + (deflection_mm[1] - deflection_mm[0]) * levels)
    return np.column_stack([np.zeros(n), size * np.cos(angle), size * np.sin(angle)])


def collect_decays(
    design: Design | str, seed: int = 0, config: ProtocolConfig | None = None, progress: bool = True
) -> list[Trajectory]:
    """Free decays from ``config.n_decays`` distinct initial deflections (see the module notes)."""
    config = config or ProtocolConfig()
    design = resolve_design(design)
    plant = TestbedPlant(design, seed=seed)
    count = int(round(config.decay_duration_s / plant.sample_period)) + 1
    by_hand = config.decay_release == "hand"
    if by_hand:
        holds = decay_pushes(plant, config.n_decays, seed, config.decay_deflection_mm)
        # frames sampled before latency has passed still show the held tip: start after them
        skip = int(math.ceil(design.sensor.latency_s / plant.sample_period - 1e-9))
    else:
        holds = decay_tensions(design, config.n_decays, seed, config.decay_fraction)
        skip = 0
    out = []
    for index, hold in enumerate(
        tqdm(holds, desc=f"decays {design.name}", disable=not progress, leave=False)
    ):
        plant.reset(seed=int(np.random.SeedSequence([int(seed), 2, index]).generate_state(1)[0]))
        tensions = plant.input_lower if by_hand else hold
        if by_hand:
            plant.push_tip(hold)
        plant.settle(tensions, 0.6 * config.hold_s, damping_scale=8.0)  # the hand steadies the tip
        first = plant.settle(tensions, 0.4 * config.hold_s)
        held_truth = plant.true_measurement()
        if by_hand:
            plant.push_tip(None)
            for _ in range(skip):
                first = plant.step(plant.input_lower)
        commands = np.tile(plant.input_lower, (count, 1))
        measurements = _record(plant, commands, first)
        release = {"push_n": hold.tolist()} if by_hand else {"hold_tensions_n": hold.tolist()}
        out.append(
            Trajectory(
                time=np.arange(count) * plant.sample_period,
                measurements=measurements,
                inputs=commands,
                measurement_names=plant.measurement_names,
                input_names=plant.input_names,
                units=_units(plant),
                metadata={
                    "kind": "decay",
                    "name": f"decay{index:02d}",
                    "index": index,
                    "design": design.name,
                    "seed": int(seed),
                    "sample_rate_hz": 1.0 / plant.sample_period,
                    "release": config.decay_release,
                    **release,
                    "held_tip_mm": held_truth[:3].tolist(),
                    "released_at_s": -skip * plant.sample_period,
                },
            )
        )
    return out


def smooth_random(rng: np.random.Generator, time: np.ndarray, bandwidth: float) -> np.ndarray:
    """Smooth random signal in [-1, 1]: random Fourier series up to ``bandwidth`` Hz."""
    duration = time[-1] - time[0] + 1e-9
    freqs = np.arange(1, int(bandwidth * duration) + 1) / duration
    weights = rng.normal(size=freqs.size) / np.sqrt(1 + (freqs / (0.5 * bandwidth)) ** 2)
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    signal = np.sin(2 * np.pi * np.outer(time, freqs) + phases) @ weights
    return signal / max(np.max(np.abs(signal)), 1e-12)


def multisine(rng: np.random.Generator, time: np.ndarray, bandwidth: float) -> np.ndarray:
    """Smooth periodic signal in [-1, 1]: a few harmonics of a 0.25-0.5 Hz fundamental."""
    fundamental = rng.uniform(0.25, 0.5)
    harmonics = np.arange(1, max(2, int(bandwidth / fundamental)) + 1)
    harmonics = rng.choice(harmonics, size=min(4, harmonics.size), replace=False)
    phases = rng.uniform(0, 2 * np.pi, harmonics.size)
    signal = np.sin(2 * np.pi * fundamental * np.outer(time, harmonics) + phases).sum(axis=1)
    return signal / max(np.max(np.abs(signal)), 1e-12)


def forced_tensions(
    plant: TestbedPlant,
    index: int,
    time: np.ndarray,
    amplitude: float,
    seed: int,
    bandwidth: float,
    co_contraction: float = 0.0,
) -> tuple[np.ndarray, str]:
    """Tensions of forced run ``index``: even runs periodic, odd runs smooth random.

    ``co_contraction`` (fraction of the tension range) adds to each opposed pair its own smooth
    common-mode pull, independent of the pair's difference, so that a model can tell what pulling
    both cables of a pair does from what pulling one does.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3, index]))
    kind = "periodic" if index % 2 == 0 else "random"
    make = multisine if kind == "periodic" else smooth_random
    span = float(plant.input_upper[0] - plant.input_lower[0])
    dy, dz, common = (make(rng, time, bandwidth) for _ in range(3))
    ramp = np.clip(time / 0.5, 0, 1)
    tensions = _pair_tensions(
        plant, ramp * amplitude * span * dy, ramp * amplitude * span * dz, ramp * 0.15 * span * (1 + common)
    )
    if co_contraction > 0:
        pairs = np.column_stack([make(rng, time, bandwidth) for _ in range(2)])
        pull = ramp[:, None] * co_contraction * span * 0.5 * (1 + pairs)
        tensions = np.clip(tensions + np.repeat(pull, 2, axis=1), plant.input_lower, plant.input_upper)
    return tensions, kind


def collect_forced(
    design: Design | str, seed: int = 0, config: ProtocolConfig | None = None, progress: bool = True
) -> list[Trajectory]:
    """Forced runs at several amplitudes (periodic and smooth random actuation)."""
    config = config or ProtocolConfig()
    design = resolve_design(design)
    plant = TestbedPlant(design, seed=seed)
    count = int(round(config.forced_duration_s / plant.sample_period))
    time = np.arange(count) * plant.sample_period
    out = []
    for index in tqdm(
        range(config.n_forced), desc=f"forced {design.name}", disable=not progress, leave=False
    ):
        amplitude = config.forced_amplitudes[index // 2 % len(config.forced_amplitudes)]
        tensions, kind = forced_tensions(
            plant, index, time, amplitude, seed, config.forced_bandwidth_hz, config.forced_co_contraction
        )
        first = plant.reset(seed=int(np.random.SeedSequence([int(seed), 4, index]).generate_state(1)[0]))
        measurements = _record(plant, tensions, first)
        out.append(
            Trajectory(
                time=time,
                measurements=measurements,
                inputs=tensions,
                measurement_names=plant.measurement_names,
                input_names=plant.input_names,
                units=_units(plant),
                metadata={
                    "kind": "forced",
                    "name": f"forced{index:02d}",
                    "index": index,
                    "excitation": kind,
                    "amplitude": amplitude,
                    "design": design.name,
                    "seed": int(seed),
                    "sample_rate_hz": 1.0 / plant.sample_period,
                },
            )
        )
    return out


def collect_references(
    design: Design | str, seed: int = 0, config: ProtocolConfig | None = None, progress: bool = True
) -> list[Trajectory]:
    """The reference trajectories (noise-free tip points and the tensions that made them)."""
    from ssmpc.testbed.references import reference_spec

    config = config or ProtocolConfig()
    design = resolve_design(design)
    out = []
    for name in tqdm(config.references, desc=f"references {design.name}", disable=not progress, leave=False):
        spec = dataclasses.replace(
            reference_spec(name), periods=config.reference_periods, lead_in_periods=config.reference_lead_in
        )
        out.append(generate_reference(spec, design, seed))
    return out


def collect_all(
    design: Design | str,
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    quick: bool = False,
    plots: bool = False,
    progress: bool = True,
    decay_release: str | None = None,
) -> dict[str, Any]:
    """Run every protocol and write DIR/decays.h5, forced.h5, references.h5, design.toml.

    ``decay_release`` (``"hand"`` or ``"cables"``, None: the protocol's default) says how the decays
    are released (see :class:`ProtocolConfig`).
    """
    design = resolve_design(design)
    config = ProtocolConfig.quick() if quick else ProtocolConfig()
    if decay_release is not None:
        config = dataclasses.replace(config, decay_release=decay_release)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = _time.perf_counter()
    root = {"design": design.name, "seed": int(seed), "quick": bool(quick), "protocol": config.to_dict()}
    files: dict[str, str] = {}
    counts: dict[str, int] = {}
    for key, collect in (
        ("decays", collect_decays),
        ("forced", collect_forced),
        ("references", collect_references),
    ):
        trajectories = collect(design, seed, config, progress)
        path = write_trajectories(out / f"{key}.h5", trajectories, dict(root, kind=key))
        files[key], counts[key] = str(path), len(trajectories)
        if plots:
            files[f"{key}_plot"] = str(
                plot_dataset(trajectories, out / f"{key}.png", title=f"{key}: {design.name}")
            )
    with atomic_path(out / "design.toml") as tmp:
        tmp.write_text(design_to_toml(design), encoding="utf-8")
    files["design"] = str(out / "design.toml")
    if plots:
        try:
            from ssmpc.testbed.render import render_png

            files["render"] = str(render_png(TestbedPlant(design, seed=seed), out / "render.png"))
        except Exception as error:  # rendering is optional: report, do not fail the collection
            files["render_error"] = f"{type(error).__name__}: {error}"
    return {
        "design": design.name,
        "out": str(out),
        "seed": int(seed),
        "quick": bool(quick),
        "files": files,
        "counts": counts,
        "wall_time_s": _time.perf_counter() - start,
    }


def plot_dataset(
    trajectories: Sequence[Trajectory],
    path: str | os.PathLike[str] | None = None,
    title: str = "",
    ax: Any = None,
) -> Any:
    """Tip y and z over time of every trajectory (and the y-z path); PNG if ``path`` is given.

    Returns the written path when ``path`` is given, else ``(fig, axes)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if ax is None:
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), gridspec_kw={"width_ratios": [2, 2, 1.3]})
    else:
        axes = np.atleast_1d(ax)
        fig = axes[0].figure
    for trajectory in trajectories:
        tip = trajectory.channels(("tip_y", "tip_z"))
        label = str(trajectory.metadata.get("name", ""))
        axes[0].plot(trajectory.time, tip[:, 0], lw=0.8, label=label)
        axes[1].plot(trajectory.time, tip[:, 1], lw=0.8)
        if len(axes) > 2:
            axes[2].plot(tip[:, 0], tip[:, 1], lw=0.6)
    axes[0].set(xlabel="time (s)", ylabel="tip_y (mm)")
    axes[1].set(xlabel="time (s)", ylabel="tip_z (mm)")
    if len(axes) > 2:
        axes[2].set(xlabel="tip_y (mm)", ylabel="tip_z (mm)", aspect="equal")
    if len(trajectories) <= 8:
        axes[0].legend(fontsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    if path is None:
        return fig, axes
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)
