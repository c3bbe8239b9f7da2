"""Plots of a sweep: tracking error of every controller against each varied parameter."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ssmpc.sweep.spec import SweepSpec

__all__ = ["plot_error_vs_parameter", "write_plots"]

#: Marker per controller (colours come from the default cycle).
_MARKERS = {"SSM-MPC": "o", "LK-MPC": "s", "CC-MPC": "^"}


def plot_error_vs_parameter(
    rows: Sequence[Mapping[str, Any]],
    parameter: str,
    controllers: Sequence[str],
    figure: str = "mean_error_mm",
    ax: Any = None,
) -> tuple[Any, Any]:
    """Scatter ``<controller>.<figure>`` against ``parameter`` over the points; returns (fig, ax).

    Text-valued parameters (e.g. ``geometry.notch_shape``) are placed at category positions; the
    error axis is logarithmic when the errors span more than a factor of 20.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 3.4), layout="constrained")
    else:
        fig = ax.figure
    raw = [row.get(parameter) for row in rows]
    categories = sorted({v for v in raw if isinstance(v, str)})
    for number, controller in enumerate(controllers):
        xs, ys = [], []
        for x, row in zip(raw, rows, strict=True):
            y = row.get(f"{controller}.{figure}")
            if x is None or y is None or not math.isfinite(y):
                continue
            if categories:
                x = categories.index(x) + 0.12 * (number - (len(controllers) - 1) / 2)
            xs.append(x)
            ys.append(y)
        ax.scatter(xs, ys, s=18, alpha=0.8, marker=_MARKERS.get(controller, "o"), label=controller)
    if categories:
        ax.set_xticks(range(len(categories)), categories)
    shown = [y for c in ax.collections for _, y in c.get_offsets()]
    if shown and min(shown) > 0 and max(shown) / min(shown) > 20:
        ax.set_yscale("log")  # failures and good points on one figure
    ax.set_xlabel(parameter)
    ax.set_ylabel(f"{figure.replace('_mm', '').replace('_', ' ')} (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig, ax


def write_plots(
    spec: SweepSpec, rows: Sequence[Mapping[str, Any]], folder: str | os.PathLike[str]
) -> list[Path]:
    """One PNG per varied parameter, ``error_vs_<parameter>.png``; returns the paths."""
    import matplotlib.pyplot as plt

    from ssmpc.datasets import atomic_path

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for parameter in spec.parameters:
        fig, ax = plot_error_vs_parameter(rows, parameter.path, spec.controllers)
        ax.set_title(
            f"{spec.name}: {sum(r['status'] == 'ok' for r in rows)} of {len(rows)} points", fontsize=9
        )
        path = out / f"error_vs_{parameter.path.replace('.', '_')}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        paths.append(path)
    return paths
