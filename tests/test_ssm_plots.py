"""Plots of a fitted SSM model return (fig, ax), draw what they should and never open a window."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models.ssm import SSMModel
from ssmpc.models.ssm.plots import plot_manifold, plot_prediction, plot_singular_values


@pytest.fixture(scope="module")
def fitted(real_data: tuple[list[Trajectory], list[Trajectory]]) -> tuple[SSMModel, list[Trajectory]]:
    decays = real_data[0]
    return SSMModel(n_state=4, order=1, alpha=1e-6).fit(decays), decays


def test_singular_values(fitted: tuple[SSMModel, list[Trajectory]], tmp_path: Path) -> None:
    model, _ = fitted
    fig, ax = plot_singular_values(model)
    kept, dropped = ax.lines
    np.testing.assert_allclose(kept.get_ydata(), model.singular_values_[:4])
    assert len(dropped.get_ydata()) == model.singular_values_.size - 4
    fig.savefig(tmp_path / "sv.png")
    assert (tmp_path / "sv.png").stat().st_size > 5000


def test_manifold_with_training_trajectories(
    fitted: tuple[SSMModel, list[Trajectory]], tmp_path: Path
) -> None:
    model, decays = fitted
    fig, ax = plot_manifold(model, decays[:3], channel="tip_y", coordinates=(0, 1))
    assert ax.name == "3d" and len(ax.lines) == 3 and len(ax.collections) == 1
    x, y, z = ax.lines[0].get_data_3d()
    np.testing.assert_allclose(z, decays[0].measurements[1:, 1])
    fig.savefig(tmp_path / "manifold.png")
    with pytest.raises(ValueError, match="`channel` must be one of"):
        plot_manifold(model, decays[:1], channel="tip_q")
    with pytest.raises(ValueError, match="`coordinates` must be two different indices in \\[0, 4\\)"):
        plot_manifold(model, decays[:1], coordinates=(0, 0))


def test_prediction_on_given_axes(fitted: tuple[SSMModel, list[Trajectory]]) -> None:
    from matplotlib.figure import Figure

    model, decays = fitted
    figure = Figure()
    axes = figure.add_subplot(1, 1, 1)
    fig, ax = plot_prediction(decays[0], model.predict(decays[0]), ax=axes)
    assert fig is figure and ax is axes and len(ax.lines) == 6


def test_the_default_ssm_behind_the_shared_path_plots_its_inner_ssm(
    real_data: tuple[list[Trajectory], list[Trajectory]],
) -> None:
    """The report's Fig. 4 plots SSM-MPC's model: the SSM behind the shared input path."""
    from ssmpc.models.input_path import InputPathModel

    decays, forced = real_data
    model = InputPathModel("ssm", {"n_state": 4, "order": 1, "alpha": 1e-6}, 0.05, "abs", (0.5,))
    model.fit(decays[:4], [run.slice(0, 400) for run in forced[:1]])
    _, ax = plot_manifold(model, decays[:2])
    x, y, z = ax.lines[0].get_data_3d()
    np.testing.assert_allclose(z, decays[0].measurements[1:, 2])  # tip_z over the inner SSM's chart
    _, ax = plot_singular_values(model)
    np.testing.assert_allclose(ax.lines[0].get_ydata(), model.inner_.singular_values_[:4])
