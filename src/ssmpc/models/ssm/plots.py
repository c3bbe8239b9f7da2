"""Plots of a fitted SSM model: the manifold with training trajectories, singular values, predictions.

Every function takes ``ax=None`` (a new figure is made without pyplot, so no window opens and no
backend is needed) and returns ``(fig, ax)``; nothing calls ``plt.show()``. The manifold and the
singular values take an SSM or a model behind the shared input path around one (the default SSM:
its inner SSM is plotted).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.ssm.embedding import delay_embed

__all__ = ["plot_manifold", "plot_singular_values", "plot_prediction"]


def _new_axes(ax: Any, projection: str | None = None) -> tuple[Any, Any]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=(6.4, 4.8))
    return fig, fig.add_subplot(1, 1, 1, projection=projection)


def _ssm(model: Any) -> Any:
    """The SSM itself: ``model``, or the inner model of a model behind the shared input path."""
    from ssmpc.models.input_path import InputPathModel

    if isinstance(model, InputPathModel):
        model._check_fitted()
        return model.inner_
    return model


def plot_singular_values(model: Any, ax: Any = None) -> tuple[Any, Any]:
    """Singular values of the embedded decay snapshots; the kept modes are highlighted."""
    model = _ssm(model)
    model._check_fitted()
    fig, ax = _new_axes(ax)
    s = np.asarray(model.singular_values_)
    index = np.arange(1, s.size + 1)
    kept = index <= model.n_chart_
    ax.semilogy(index[kept], s[kept], "o", color="C3", label=f"kept (n = {model.n_chart_})")
    ax.semilogy(index[~kept], np.maximum(s[~kept], 1e-300), "o", color="0.6", label="discarded")
    ax.set_xlabel("mode")
    ax.set_ylabel("singular value")
    ax.set_xticks(index)
    ax.legend()
    return fig, ax


def plot_manifold(
    model: Any,
    trajectories: Sequence[Trajectory] = (),
    channel: str | None = None,
    coordinates: tuple[int, int] = (0, 1),
    ax: Any = None,
    grid: int = 30,
) -> tuple[Any, Any]:
    """The learned manifold (like the paper's Fig. 4 b/e): a measurement channel over two reduced
    coordinates, decoded on a grid (other coordinates zero), with the training trajectories."""
    model = _ssm(model)
    model._check_fitted()
    names = list(model.measurement_names_)
    channel = channel or ("tip_z" if "tip_z" in names else names[-1])
    if channel not in names:
        raise ValueError(f"`channel` must be one of {names}; received {channel!r}")
    i, j = coordinates
    if not (0 <= i < model.n_chart_ and 0 <= j < model.n_chart_ and i != j):
        raise ValueError(
            f"`coordinates` must be two different indices in [0, {model.n_chart_}); received {coordinates!r}"
        )
    fig, ax = _new_axes(ax, projection="3d")
    c = names.index(channel)
    paths = []
    for t in trajectories:
        x = model._chart(delay_embed(t.measurements, model.n_history_ - 1))
        paths.append((x, t.measurements[model.n_history_ - 1 :, c]))
    if paths:
        xs = np.vstack([p[0] for p in paths])
        lo, hi = np.nanmin(xs, axis=0), np.nanmax(xs, axis=0)
    else:
        hi = np.asarray(model.state_scale_)
        lo = -hi
    g1, g2 = np.meshgrid(np.linspace(lo[i], hi[i], grid), np.linspace(lo[j], hi[j], grid))
    states = np.zeros(g1.shape + (model.n_state_,))
    states[..., i], states[..., j] = g1, g2
    surface = model.decode(states)[..., c]
    ax.plot_surface(g1, g2, surface, cmap="viridis", alpha=0.45, linewidth=0)
    for k, (x, y) in enumerate(paths):
        ax.plot(x[:, i], x[:, j], y, color=f"C{k % 10}", linewidth=0.8)
    ax.set_xlabel(f"x{i + 1}")
    ax.set_ylabel(f"x{j + 1}")
    ax.set_zlabel(f"{channel} (mm)")
    return fig, ax


def plot_prediction(
    measured: Trajectory,
    predicted: Trajectory,
    channels: Sequence[str] | None = None,
    ax: Any = None,
) -> tuple[Any, Any]:
    """Open-loop prediction (dashed) against the measurements (solid), one colour per channel."""
    fig, ax = _new_axes(ax)
    channels = (
        list(channels)
        if channels is not None
        else [n for n in ("tip_x", "tip_y", "tip_z") if n in measured.measurement_names]
        or list(measured.measurement_names)
    )
    y, yhat = measured.channels(channels), predicted.channels(channels)
    for k, name in enumerate(channels):
        ax.plot(measured.time, y[:, k], color=f"C{k}", linewidth=1.0, label=f"{name} measured")
        ax.plot(predicted.time, yhat[:, k], "--", color=f"C{k}", linewidth=1.0, label=f"{name} predicted")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position (mm)")
    ax.legend(fontsize="small", ncol=2)
    return fig, ax
