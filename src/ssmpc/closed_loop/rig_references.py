"""References on a rig: measured through it, in its own frame, inside its measured workspace.

A testbed reference is recorded from the simulation driven open loop by periodic commands
(:mod:`ssmpc.testbed.references`). A rig has no simulation to ask, and its tracker reports its own
frame (e.g. minus the rest pose), so a testbed reference means nothing there. ``ssmpc collect
--plant`` therefore records the references *through the rig* the same way: the periodic command
pattern of each reference (a circle or figure-8 with the Lujan breathing timing, at the spec's
amplitude and bias of the range from the safe command), a lead-in period, then whole periods whose
measured frames are averaged phase by phase (the tracker noise drops by the square root of their
number). They go to ``DIR/references/NAME.h5``, with the tuning circle
(:func:`ssmpc.closed_loop.tuning.tuning_reference`'s spec); ``ssmpc tune --plant`` and ``ssmpc
track --plant --data DIR --reference NAME`` use them.

Which way each input pulls is data: ``[rig] input_axes``, one of ``"y+"``, ``"y-"``, ``"z+"``,
``"z-"`` (a one-sided input, e.g. a cable, pulling toward that side) or ``"y"``, ``"z"`` (a signed
input) per input. Default: four inputs are ``y+, y-, z+, z-`` (the testbed's cables), two are
``y, z`` (the bundled real rig's motors).

The **measured workspace** (``DIR/collection.json``) is the box of every finite frame recorded
during the collection, per channel. A reference outside it, widened by ``WORKSPACE_MARGIN`` of its
extent (at least ``WORKSPACE_MARGIN_MM``), is refused before anything moves.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.datasets import Trajectory, read_trajectories

__all__ = [
    "INPUT_AXES",
    "WORKSPACE_MARGIN",
    "WORKSPACE_MARGIN_MM",
    "default_input_axes",
    "check_input_axes",
    "pull_commands",
    "reference_commands",
    "decay_holds",
    "average_periods",
    "measured_workspace",
    "write_collection_summary",
    "read_collection_summary",
    "check_in_workspace",
    "load_rig_reference",
]

INPUT_AXES = ("y+", "y-", "z+", "z-", "y", "z")
#: A reference may leave the measured workspace box by this fraction of the box's extent ...
WORKSPACE_MARGIN = 0.1
#: ... or by this many mm, whichever is larger.
WORKSPACE_MARGIN_MM = 0.5


def default_input_axes(n_inputs: int) -> tuple[str, ...] | None:
    """The default ``input_axes`` for ``n_inputs`` (see the module notes), None without one."""
    return {4: ("y+", "y-", "z+", "z-"), 2: ("y", "z")}.get(n_inputs)


def check_input_axes(
    axes: Sequence[str] | None, input_names: Sequence[str], where: str = "rig.input_axes"
) -> tuple[str, ...]:
    """``axes`` (or the default for the number of inputs) checked against the inputs."""
    if axes is None:
        default = default_input_axes(len(input_names))
        if default is None:
            raise ValueError(
                f"`{where}` is needed for {len(input_names)} inputs {list(input_names)}: one of "
                f"{list(INPUT_AXES)} per input (there is a default for 2 or 4 inputs only)"
            )
        return default
    axes = tuple(axes)
    if len(axes) != len(input_names) or any(a not in INPUT_AXES for a in axes):
        raise ValueError(
            f"`{where}` must give one of {list(INPUT_AXES)} per input {list(input_names)}; "
            f"received {list(axes)}"
        )
    return axes


def pull_commands(
    dy: np.ndarray,
    dz: np.ndarray,
    amplitude: np.ndarray | float,
    bias: float,
    lower: np.ndarray,
    upper: np.ndarray,
    safe: np.ndarray,
    axes: Sequence[str],
) -> np.ndarray:
    """(samples, inputs) commands for a differential pull ``(dy, dz)`` in [-1, 1] per sample, at
    ``amplitude`` of each input's range from the safe command: a one-sided input ("y+") pulls toward
    its side on top of ``bias``, a signed one ("y") both ways. On four antagonistic cables this is
    the testbed's tension pattern (:func:`ssmpc.testbed.references.reference_tensions`)."""
    lower, upper, safe = (np.asarray(v, float) for v in (lower, upper, safe))
    dy, dz = np.atleast_1d(np.asarray(dy, float)), np.atleast_1d(np.asarray(dz, float))
    amplitude = np.broadcast_to(np.asarray(amplitude, float), dy.shape)
    out = np.empty((dy.size, len(axes)))
    for i, axis in enumerate(axes):
        signal = dy if axis[0] == "y" else dz
        if len(axis) == 1:  # a signed input about the safe command
            half = min(upper[i] - safe[i], safe[i] - lower[i])
            out[:, i] = safe[i] + amplitude * half * signal
        else:  # one-sided (a cable): bias, then the pull toward its side
            span = upper[i] - safe[i]
            pull = np.maximum(signal if axis[1] == "+" else -signal, 0)
            out[:, i] = safe[i] + bias * span + amplitude * span * pull
    return np.clip(out, lower, upper)


def reference_commands(
    spec: Any,
    time: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    safe: np.ndarray,
    axes: Sequence[str],
) -> np.ndarray:
    """(samples, inputs) commands tracing ``spec`` (a :class:`~ssmpc.testbed.references.ReferenceSpec`)."""
    from ssmpc.testbed.references import path_direction

    dy, dz = path_direction(spec, np.asarray(time, float))
    return pull_commands(dy, dz, spec.amplitude, spec.bias, lower, upper, safe, axes)


def decay_holds(
    n: int,
    seed: int,
    fraction: tuple[float, float],
    lower: np.ndarray,
    upper: np.ndarray,
    safe: np.ndarray,
    axes: Sequence[str],
) -> np.ndarray:
    """(n, inputs) distinct decay holds: pull directions spread over 360 deg, magnitudes over
    ``fraction`` of the range (as the testbed's cable release,
    :func:`ssmpc.testbed.protocols.decay_tensions`), so that antagonistic inputs never pull against
    each other and the deflections span the workspace."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    k = np.arange(n)
    angle = 2 * np.pi * k / max(n, 1) + rng.uniform(-0.15, 0.15, n)
    levels = (k * 7) % max(n, 1) / max(n - 1, 1)
    magnitude = fraction[0] + (fraction[1] - fraction[0]) * levels
    return pull_commands(np.cos(angle), np.sin(angle), magnitude, 0.0, lower, upper, safe, axes)


def average_periods(measured: np.ndarray, period_samples: int) -> np.ndarray:
    """(period_samples, channels): the mean over whole periods of ``measured`` (NaN rows ignored)."""
    whole = measured.shape[0] // period_samples
    if whole < 1:
        raise ValueError(
            f"a reference needs at least one whole period of {period_samples} samples; received "
            f"{measured.shape[0]}"
        )
    stacked = measured[: whole * period_samples].reshape(whole, period_samples, -1)
    if not np.isnan(stacked).any():
        return stacked.mean(axis=0)
    counts = np.sum(np.all(np.isfinite(stacked), axis=2), axis=0)
    mean = np.full(stacked.shape[1:], np.nan)
    seen = counts > 0
    if seen.sum() < 2:
        raise ValueError("a reference was measured at fewer than 2 phases (the tracker dropped the rest)")
    mean[seen] = np.nanmean(stacked[:, seen], axis=0)
    # a phase no period measured (a dropped frame): interpolated from its neighbours, periodically
    phase = np.arange(period_samples)
    for c in range(mean.shape[1]):
        mean[~seen, c] = np.interp(phase[~seen], phase[seen], mean[seen, c], period=period_samples)
    return mean


def measured_workspace(trajectories: Sequence[Trajectory]) -> dict[str, Any]:
    """Per channel, the smallest and largest finite value over ``trajectories``."""
    names = tuple(trajectories[0].measurement_names)
    rows = np.vstack([t.measurements for t in trajectories])
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    return {"channels": list(names), "min": rows.min(axis=0).tolist(), "max": rows.max(axis=0).tolist()}


def write_collection_summary(out_dir: str | Path, summary: dict[str, Any]) -> Path:
    """``DIR/collection.json`` (the workspace, the rest pose, what was recorded)."""
    from ssmpc.io import to_jsonable

    path = Path(out_dir) / "collection.json"
    path.write_text(json.dumps(to_jsonable(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def read_collection_summary(data_dir: str | Path) -> dict[str, Any]:
    """``DIR/collection.json`` as written by ``ssmpc collect --plant`` (a clear error without one)."""
    path = Path(data_dir) / "collection.json"
    if not path.is_file():
        raise ValueError(
            f"`--data` {data_dir}: no collection.json there; pass the directory `ssmpc collect --plant` wrote"
        )
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from error
    workspace = summary.get("workspace") if isinstance(summary, dict) else None
    if not isinstance(workspace, dict) or not {"channels", "min", "max"} <= set(workspace):
        raise ValueError(f"{path}: `workspace` (channels, min, max) is missing")
    return summary


def check_in_workspace(reference: Trajectory, workspace: dict[str, Any], where: str = "--reference") -> None:
    """Refuse ``reference`` when any of its points leaves the measured workspace (module notes)."""
    channels = list(workspace["channels"])
    if list(reference.measurement_names) != channels:
        raise ValueError(
            f"`{where}`: its channels {list(reference.measurement_names)} must be the rig's {channels}"
        )
    low, high = np.asarray(workspace["min"], float), np.asarray(workspace["max"], float)
    margin = np.maximum(WORKSPACE_MARGIN * (high - low), WORKSPACE_MARGIN_MM)
    values = reference.measurements
    outside = (values < low - margin) | (values > high + margin)
    if np.any(outside):
        k, c = np.argwhere(outside)[0]
        raise ValueError(
            f"`{where}` leaves the workspace measured during the collection: {channels[c]} = "
            f"{values[k, c]:.2f} mm at t = {reference.time[k]:.2f} s, expected within "
            f"[{low[c] - margin[c]:.2f}, {high[c] + margin[c]:.2f}] mm (the recorded range widened by "
            f"{WORKSPACE_MARGIN:.0%}); nothing was sent"
        )


def load_rig_reference(name_or_path: str, data_dir: str | Path | None) -> Trajectory:
    """A reference for a rig: a name recorded by the collection in ``data_dir`` or a dataset path."""
    from ssmpc.testbed.references import REFERENCE_NAMES

    text = str(name_or_path)
    recorded = {p.stem for p in (Path(data_dir) / "references").glob("*.h5")} if data_dir else set()
    if text in recorded or (text in REFERENCE_NAMES and data_dir is not None):
        path = Path(data_dir) / "references" / f"{text}.h5"  # type: ignore[arg-type]
        if not path.is_file():
            raise ValueError(
                f"`--reference` {text}: the collection in {data_dir} has no such reference; it holds "
                f"{sorted(recorded)}"
            )
        (reference,) = read_trajectories(path)
        return reference
    if text in REFERENCE_NAMES:
        raise ValueError(
            f"`--reference` {text} names a reference of the testbed, in the testbed's frame; on a rig pass "
            "`--data DIR` (the directory `ssmpc collect --plant` wrote, which records it through the rig) "
            "or a reference file measured in the tracker's frame"
        )
    from ssmpc.testbed.references import load_reference

    return load_reference(text)


def finite_period(period_s: float, sample_period: float) -> int:
    """Samples per period (a whole number of samples, or a clear error)."""
    samples = period_s / sample_period
    if not math.isclose(samples, round(samples), rel_tol=0, abs_tol=1e-6) or round(samples) < 2:
        raise ValueError(
            f"a reference period of {period_s:g} s is not a whole number (>= 2) of samples of "
            f"{sample_period:g} s"
        )
    return int(round(samples))
