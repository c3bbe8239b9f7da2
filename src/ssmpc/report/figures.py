"""Figures of the reproduction report. Every plot takes ``ax=None`` and returns ``(fig, ax)``.

No pyplot: figures are :class:`matplotlib.figure.Figure` objects saved with the Agg canvas, so no
window opens and no backend needs configuring.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ssmpc.datasets import atomic_path
from ssmpc.datasets.trajectory import Trajectory
from ssmpc.report.records import ControllerSummary

__all__ = [
    "CONTROLLER_COLOURS",
    "plot_error_bars",
    "plot_spot_errors",
    "plot_spot_paths",
    "plot_tracking_path",
    "plot_tracking_error",
    "save_png",
]

#: The paper's Fig. 3 colours: SSM-MPC red, LK-MPC blue, CC-MPC yellow.
CONTROLLER_COLOURS = {"SSM-MPC": "tab:red", "LK-MPC": "tab:blue", "CC-MPC": "goldenrod"}


def _axes(ax: Any, figsize: tuple[float, float] = (6.4, 4.0)) -> tuple[Any, Any]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot(1, 1, 1)


def save_png(fig: Any, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Save ``fig`` as a PNG at ``path`` atomically; returns the path."""
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    target.chmod(0o644)
    return target


def _or_nan(value: float | None) -> float:
    return np.nan if value is None else value


def plot_error_bars(
    overall: Mapping[str, Mapping[str, ControllerSummary]], ax: Any = None
) -> tuple[Any, Any]:
    """Mean tracking error per design and controller (bars, p95 as whiskers) and the paper's values (x)."""
    fig, ax = _axes(ax, (7.0, 3.8))
    designs = list(overall)
    controllers = sorted({c for v in overall.values() for c in v}, key=list(CONTROLLER_COLOURS).index)
    width = 0.8 / max(len(controllers), 1)
    for j, controller in enumerate(controllers):
        x = np.arange(len(designs)) + (j - (len(controllers) - 1) / 2) * width
        rows = [overall[d].get(controller) for d in designs]
        mean = np.array([_or_nan(None if r is None else r.mean_error_mm) for r in rows], float)
        p95 = np.array([_or_nan(None if r is None else r.p95_error_mm) for r in rows], float)
        ax.bar(x, mean, width, color=CONTROLLER_COLOURS.get(controller), label=controller, alpha=0.85)
        ax.errorbar(
            x,
            mean,
            yerr=[np.zeros_like(mean), np.clip(p95 - mean, 0, None)],
            fmt="none",
            ecolor="0.3",
            capsize=3,
            lw=0.8,
        )
        paper = [None if r is None else r.paper_mean_error_mm for r in rows]
        px = [xi for xi, p in zip(x, paper, strict=True) if p is not None]
        py = [p for p in paper if p is not None]
        if py:
            ax.plot(px, py, "kx", ms=8, mew=2, label="paper" if j == 0 else None)
    ax.set_xticks(np.arange(len(designs)), designs)
    ax.set_ylabel("mean tracking error (mm)")
    ax.set_yscale("log")
    ax.set_title("tracking error (bars: mean over references, whisker: p95; x: paper)")
    ax.legend(fontsize="small")
    return fig, ax


def _tip(log: Trajectory, prefix: str) -> np.ndarray:
    return log.channels([f"{prefix}:tip_x", f"{prefix}:tip_y", f"{prefix}:tip_z"])


def plot_tracking_path(
    log: Trajectory, label: str = "", colour: str | None = None, ax: Any = None, skip: int | None = None
) -> tuple[Any, Any]:
    """Reference (black) and true tip (colour) in the y-z plane of one closed-loop log."""
    fig, ax = _axes(ax, (4.0, 4.0))
    skip = int(log.metadata.get("metrics", {}).get("skipped_samples", 0)) if skip is None else skip
    ref, tip = _tip(log, "ref")[skip:], _tip(log, "true")[skip:]
    ax.plot(ref[:, 1], ref[:, 2], color="black", lw=1.0, label="reference")
    ax.plot(tip[:, 1], tip[:, 2], color=colour, lw=0.9, label=label or "tip")
    error = np.nanmean(np.linalg.norm(tip - ref, axis=1))
    ax.set_title(f"{label} {log.metadata.get('name', '')}: {error:.3f} mm".strip(), fontsize="medium")
    ax.set_xlabel("tip y (mm)")
    ax.set_ylabel("tip z (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize="x-small", loc="upper right")
    return fig, ax


def plot_tracking_error(logs: Mapping[str, Trajectory], ax: Any = None) -> tuple[Any, Any]:
    """True-tip error over time of one log per controller."""
    fig, ax = _axes(ax, (7.0, 3.0))
    for label, log in logs.items():
        error = np.linalg.norm(_tip(log, "true") - _tip(log, "ref"), axis=1)
        ax.plot(log.time, error, color=CONTROLLER_COLOURS.get(label), lw=0.9, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip error (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize="small")
    return fig, ax


def plot_spot_errors(series: Mapping[str, Mapping[str, Sequence[float]]], ax: Any = None) -> tuple[Any, Any]:
    """Spot-to-tumour error over time per controller, and with the tip left at rest (grey)."""
    fig, ax = _axes(ax, (7.0, 3.2))
    baseline_drawn = False
    for label, values in series.items():
        t = np.asarray(values["time_s"], float)
        if not baseline_drawn and "uncompensated_mm" in values:
            ax.plot(
                t, np.asarray(values["uncompensated_mm"], float), color="0.6", lw=1.0, label="no compensation"
            )
            baseline_drawn = True
        ax.plot(
            t, np.asarray(values["error_mm"], float), color=CONTROLLER_COLOURS.get(label), lw=0.9, label=label
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("spot-to-tumour error (mm)")
    ax.legend(fontsize="small")
    return fig, ax


def plot_spot_paths(
    series: Mapping[str, Mapping[str, Any]], tumour_uv_mm: Sequence[float], axes: Any = None
) -> tuple[Any, Any]:
    """Spot path on the tissue face (tissue frame y, z) per controller around the tumour point (left)
    and the spot error over time (right); ``series[label]`` as written by the reproduce."""
    if axes is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10.0, 3.8), layout="constrained")
        axes = (fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2))
    else:
        fig = axes[0].figure
    left, right = axes
    baseline_drawn = False
    for label, values in series.items():
        colour = CONTROLLER_COLOURS.get(label.split(" ")[0])
        style = "--" if "predicted" in label else "-"
        where = np.asarray(values.get("spot_tissue_mm", []), float)
        if where.ndim == 2 and where.shape[1] == 3:
            left.plot(where[:, 1], where[:, 2], style, color=colour, lw=0.7, label=label)
        t = np.asarray(values["time_s"], float)
        if not baseline_drawn and "uncompensated_mm" in values:
            right.plot(
                t, np.asarray(values["uncompensated_mm"], float), color="0.6", lw=1.0, label="no compensation"
            )
            baseline_drawn = True
        right.plot(t, np.asarray(values["error_mm"], float), style, color=colour, lw=0.8, label=label)
    left.plot([tumour_uv_mm[0]], [tumour_uv_mm[1]], "k+", ms=10, label="tumour point")
    left.set_xlabel("tissue y (mm)")
    left.set_ylabel("tissue z (mm)")
    left.set_aspect("equal", adjustable="datalim")
    left.legend(fontsize="x-small")
    right.set_xlabel("time (s)")
    right.set_ylabel("spot-to-tumour error (mm)")
    right.legend(fontsize="x-small")
    return fig, axes
