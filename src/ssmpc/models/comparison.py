"""Open-loop prediction comparison of several surrogate models (the paper's Fig. 3, row 2).

Every model starts from the same measured sample (the first one at which the model with the
longest encoder history can be encoded), is encoded from the measurements up to it, and is then
driven open loop by the same recorded input sequence; with ``horizon`` all models restart from
the measurements at the same instants. Errors are computed on the predicted samples only, and
only where a measurement was received: dropped tracker frames (NaN rows) are interpolated for
the encoders but never scored.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ssmpc.datasets.resample import fill_dropped_frames, resample_uniform
from ssmpc.datasets.trajectory import TIP_CHANNELS, Trajectory
from ssmpc.models.base import SurrogateModel
from ssmpc.models.prediction import prediction_errors

__all__ = [
    "PredictionComparison",
    "compare_predictions",
    "plot_prediction_comparison",
    "fill_dropped",
    "MODEL_COLOURS",
    "model_colour",
]

#: Colours of the paper's Fig. 3: SSM red, linear Koopman blue, constant curvature yellow.
MODEL_COLOURS = {"ssm": "tab:red", "koopman": "tab:blue", "cc": "goldenrod"}


def model_colour(label: str) -> str | None:
    """The Fig. 3 colour of a model label (a kind, or ``<kind>+path`` behind the shared input path)."""
    return MODEL_COLOURS.get(label.split("+", 1)[0])


@dataclasses.dataclass(frozen=True, eq=False)
class PredictionComparison:
    """Result of :func:`compare_predictions`.

    ``measured[i]`` and ``predicted[name][i]`` share their time stamps (from the common start);
    ``metrics[name]`` pools all trajectories, ``per_trajectory[name][i]`` is trajectory ``i``.
    """

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    measured: tuple[Trajectory, ...]
    predicted: Mapping[str, tuple[Trajectory, ...]]
    metrics: Mapping[str, Mapping[str, float]]
    per_trajectory: Mapping[str, tuple[Mapping[str, float], ...]]
    start_index: int
    horizon: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable figures (no arrays)."""
        return {
            "horizon_s": self.horizon,
            "start_index": int(self.start_index),
            "n_trajectories": len(self.measured),
            "trajectories": [str(t.metadata.get("name", i)) for i, t in enumerate(self.measured)],
            "models": {
                name: {
                    "kind": kind,
                    **dict(self.metrics[name]),
                    "per_trajectory": [dict(m) for m in self.per_trajectory[name]],
                }
                for name, kind in zip(self.names, self.kinds, strict=True)
            },
        }


def fill_dropped(trajectory: Trajectory) -> Trajectory:
    """Dropped tracker frames (NaN rows) linearly interpolated in time, so encoders can restart."""
    z = trajectory.measurements
    if np.all(np.isfinite(z)):
        return trajectory
    if not np.any(np.all(np.isfinite(z), axis=1)):
        raise ValueError(f"the `measurements` of {trajectory!r} must hold a complete sample; received none")
    return trajectory.replace(measurements=fill_dropped_frames(z, trajectory.time))


def _prepared(model: SurrogateModel, trajectory: Trajectory, index: int) -> Trajectory:
    """The trajectory in the model's channels and input order, with rest inputs if it has none."""
    where = f"trajectory {index} ({trajectory!r})"
    missing = [n for n in model.measurement_names_ if n not in trajectory.measurement_names]
    if missing:
        raise ValueError(f"{where} lacks the {model.kind} model's channels {missing}")
    t = trajectory.select(model.measurement_names_)
    if model.n_input_:
        if t.inputs is None:
            rest = np.asarray(model.input_rest_, float)
            t = t.replace(inputs=np.tile(rest, (t.n_samples, 1)), input_names=tuple(model.input_names_))
        else:
            absent = [n for n in model.input_names_ if n not in t.input_names]
            if absent:
                raise ValueError(
                    f"{where} must have the {model.kind} model's inputs {list(model.input_names_)}; "
                    f"received {list(t.input_names)}"
                )
            order = [t.input_names.index(n) for n in model.input_names_]
            t = t.replace(inputs=t.inputs[:, order], input_names=tuple(model.input_names_))
    if model.time_domain == "discrete" and not math.isclose(t.sample_period, model.dt_, rel_tol=1e-2):
        raise ValueError(
            f"{where} is sampled every {t.sample_period:.6g} s but the discrete-time {model.kind} model "
            f"steps {model.dt_:.6g} s; resample the data to the model's rate"
        )
    return t


def compare_predictions(
    models: Mapping[str, SurrogateModel] | Sequence[SurrogateModel],
    trajectories: Sequence[Trajectory],
    horizon: float | None = None,
    resample: bool = True,
) -> PredictionComparison:
    """Open-loop predictions of every model from identical initial samples and input sequences.

    ``models`` maps a label to a fitted model (a sequence is labelled by kind, with a suffix for
    repeats). ``horizon`` (s) restarts all predictions from the measurements every ``horizon``
    seconds; ``None`` predicts each trajectory in one open-loop run. With a discrete-time model
    (Koopman), ``resample`` first interpolates trajectories sampled at another rate onto its rate
    (all models then see the same resampled data).
    """
    if isinstance(models, SurrogateModel):
        raise TypeError("`models` must be a mapping or sequence of models; received a single model")
    if not isinstance(models, Mapping):
        labelled: dict[str, SurrogateModel] = {}
        for model in models:
            label, n = model.label, 2
            while label in labelled:
                label, n = f"{model.label}{n}", n + 1
            labelled[label] = model
        models = labelled
    if not models:
        raise ValueError("`models` must hold at least one model; received none")
    for name, model in models.items():
        if not isinstance(model, SurrogateModel):
            raise TypeError(f"`models[{name!r}]` must be a SurrogateModel; received {type(model).__name__}")
        model._check_fitted()
        if not set(TIP_CHANNELS) <= set(model.measurement_names_):
            raise ValueError(f"model {name!r} must predict the tip channels {list(TIP_CHANNELS)}")
    if isinstance(trajectories, Trajectory) or not trajectories:
        raise ValueError("`trajectories` must be a non-empty sequence of Trajectory")
    if horizon is not None and not (
        isinstance(horizon, int | float) and math.isfinite(horizon) and horizon > 0
    ):
        raise ValueError(f"`horizon` must be None or a positive number of seconds; received {horizon!r}")
    rates = sorted({round(1.0 / m.dt_, 6) for m in models.values() if m.time_domain == "discrete"})
    if len(rates) > 1:
        raise ValueError(
            f"discrete-time models must share one sample rate to be compared; received {rates} Hz"
        )
    if rates and resample:
        trajectories = [
            t
            if math.isclose(t.sample_period, 1.0 / rates[0], rel_tol=1e-3)
            else resample_uniform(t, rates[0])
            for t in trajectories
        ]
    start = max(m.n_history_ for m in models.values()) - 1
    measured = []
    predicted: dict[str, list[Trajectory]] = {name: [] for name in models}
    for i, trajectory in enumerate(trajectories):
        if trajectory.n_samples < start + 3:
            raise ValueError(f"trajectory {i} ({trajectory!r}) needs at least {start + 3} samples")
        reference = trajectory.slice(start)
        measured.append(reference)
        for name, model in models.items():
            t = _prepared(model, fill_dropped(trajectory), i).slice(start - (model.n_history_ - 1))
            p = model.predict(t, horizon=horizon).slice(model.n_history_ - 1)
            predicted[name].append(p)
    metrics, per_trajectory = {}, {}
    for name in models:
        metrics[name] = prediction_errors(measured, predicted[name], skip=1)
        per_trajectory[name] = tuple(
            prediction_errors([y], [p], skip=1) for y, p in zip(measured, predicted[name], strict=True)
        )
    return PredictionComparison(
        names=tuple(models),
        kinds=tuple(m.label for m in models.values()),
        measured=tuple(measured),
        predicted={k: tuple(v) for k, v in predicted.items()},
        metrics=metrics,
        per_trajectory=per_trajectory,
        start_index=start,
        horizon=None if horizon is None else float(horizon),
    )


def plot_prediction_comparison(
    comparison: PredictionComparison,
    index: int = 0,
    channels: Sequence[str] = TIP_CHANNELS,
    ax: Any = None,
) -> tuple[Any, Any]:
    """Measured and predicted channels of trajectory ``index`` over time, one axes per channel.

    ``ax`` is None (a new figure), one Axes (one channel) or a sequence of one Axes per channel.
    Returns ``(fig, ax)``: ``ax`` is the Axes for one channel, else the list of Axes.
    """
    from matplotlib.figure import Figure  # no pyplot: works on any backend, saves with Agg

    if not 0 <= index < len(comparison.measured):
        raise ValueError(f"`index` must be in [0, {len(comparison.measured)}); received {index}")
    channels = tuple(channels)
    if not channels:
        raise ValueError("`channels` must name at least one channel")
    if ax is None:
        fig = Figure(figsize=(8, 2.2 * len(channels)), layout="constrained")
        axes = list(fig.subplots(len(channels), 1, sharex=True, squeeze=False)[:, 0])
    else:
        axes = [ax] if not isinstance(ax, Sequence | np.ndarray) else list(np.ravel(ax))
        if len(axes) != len(channels):
            raise ValueError(f"`ax` must hold one Axes per channel ({len(channels)}); received {len(axes)}")
        fig = axes[0].figure
    y = comparison.measured[index]
    styles: dict[str, str] = {}
    seen: dict[str, int] = {}
    for name, kind in zip(comparison.names, comparison.kinds, strict=True):
        styles[name] = ("-", "--", ":", "-.")[seen.get(kind, 0) % 4]
        seen[kind] = seen.get(kind, 0) + 1
    for axis, channel in zip(axes, channels, strict=True):
        axis.plot(y.time, y.channels([channel])[:, 0], color="black", lw=1.2, label="measured")
        for name, kind in zip(comparison.names, comparison.kinds, strict=True):
            p = comparison.predicted[name][index]
            error = comparison.per_trajectory[name][index]["mean_error_mm"]
            axis.plot(
                p.time,
                p.channels([channel])[:, 0],
                color=model_colour(kind),
                ls=styles[name],
                lw=1.0,
                label=f"{name} ({error:.2f} mm)",
            )
        axis.set_ylabel(f"{channel} (mm)")
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(loc="upper right", fontsize="x-small", ncol=min(3, len(comparison.names) + 1))
    return fig, (axes if len(axes) > 1 else axes[0])
