"""Open-loop prediction comparison (ssmpc.models.comparison) and ``ssmpc compare prediction``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from ssmpc.datasets import TIP2_CHANNELS, TIP_CHANNELS, Trajectory, write_trajectories
from ssmpc.models import save_model
from ssmpc.models.comparison import PredictionComparison, compare_predictions, plot_prediction_comparison
from ssmpc.models.constant_curvature import ConstantCurvatureModel, arc_points
from ssmpc.models.koopman import KoopmanModel
from ssmpc.models.prediction import prediction_errors

TENSIONS = ("tension_y_pos", "tension_y_neg", "tension_z_pos", "tension_z_neg")
DT = 0.01


def _run(seed: int, samples: int, kind: str, forced: bool = True) -> Trajectory:
    """A CC system (3 and 3.6 Hz, damping 0.1) driven by smooth tension differences."""
    rng = np.random.default_rng(seed)
    t = DT * np.arange(samples)
    drive = np.column_stack(
        [np.sin(2 * np.pi * rng.uniform(0.3, 2) * t + rng.uniform(0, 6)) * 3 for _ in range(2)]
    )
    drive *= forced
    bend = np.empty((samples, 2))
    for j, omega in enumerate(2 * np.pi * np.array([3.0, 3.6])):
        A = np.array([[0.0, 1.0], [-(omega**2), -0.2 * omega]])
        B = np.array([[0.0, 0.0], [0.02 * omega**2, -0.03 * j * omega**2]])
        Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 2))), DT)
        x = np.array([rng.uniform(-0.2, 0.2), 0.0])
        for k in range(samples):
            bend[k, j] = x[0]
            x = Ad @ x + Bd @ [drive[k, j], 1.0]
    tensions = 2.0 + np.column_stack(
        [
            np.maximum(drive[:, 0], 0),
            np.maximum(-drive[:, 0], 0),
            np.maximum(drive[:, 1], 0),
            np.maximum(-drive[:, 1], 0),
        ]
    )
    return Trajectory(
        time=t,
        measurements=arc_points(bend, 94.0, 5.0),
        inputs=tensions,
        measurement_names=TIP_CHANNELS + TIP2_CHANNELS,
        input_names=TENSIONS,
        metadata={"kind": kind, "name": f"{kind}{seed}"},
    )


@pytest.fixture(scope="module")
def data() -> tuple[list[Trajectory], list[Trajectory]]:
    decays = [_run(s, 120, "decay", forced=False) for s in range(3)]
    return decays, [_run(10, 800, "forced"), _run(11, 400, "forced")]


@pytest.fixture(scope="module")
def models(data) -> dict:
    decays, forced = data
    return {
        "koopman": KoopmanModel(delays=2, dimension=22).fit(decays, forced[:1]),
        "cc": ConstantCurvatureModel(bending_length=94.0, cap_length=5.0).fit(decays, forced[:1]),
    }


def test_identical_initial_samples_and_inputs(data, models) -> None:
    _, forced = data
    comparison = compare_predictions(models, forced[1:])
    assert comparison.start_index == 2  # the Koopman model needs 3 samples, the CC model 2
    measured = comparison.measured[0]
    np.testing.assert_array_equal(measured.time, forced[1].time[2:])
    for name in models:
        np.testing.assert_array_equal(comparison.predicted[name][0].time, measured.time)
    # the CC model is started one sample later than its own predict() would start
    direct = models["cc"].predict(forced[1].slice(1)).slice(1)
    np.testing.assert_array_equal(comparison.predicted["cc"][0].measurements, direct.measurements)
    for name in models:
        expected = prediction_errors(comparison.measured, comparison.predicted[name], skip=1)
        assert comparison.metrics[name] == expected
    # the data are a CC system; what remains is the encoder's backward-difference rate (0.09 mm)
    assert comparison.metrics["cc"]["mean_error_mm"] < 0.15
    assert comparison.metrics["koopman"]["mean_error_mm"] > comparison.metrics["cc"]["mean_error_mm"]


def test_horizon_restarts_every_model_from_the_measurements(data, models) -> None:
    _, forced = data
    comparison = compare_predictions(models, forced[1:], horizon=0.5)
    restarts = np.arange(0, comparison.measured[0].n_samples, 50)
    # Koopman decodes its encoded state exactly (C = [I 0]), so restarts hit the measurements
    np.testing.assert_array_equal(
        comparison.predicted["koopman"][0].measurements[restarts],
        comparison.measured[0].measurements[restarts],
    )
    between = comparison.predicted["koopman"][0].measurements[restarts[1] - 1]
    assert not np.array_equal(between, comparison.measured[0].measurements[restarts[1] - 1])
    unrestarted = compare_predictions(models, forced[1:])
    assert comparison.metrics["koopman"]["mean_error_mm"] < unrestarted.metrics["koopman"]["mean_error_mm"]


def test_sequence_of_models_rest_inputs_and_json(data, models) -> None:
    decays, _ = data
    bare = [d.replace(inputs=None, input_names=()) for d in decays]
    comparison = compare_predictions([models["koopman"], models["cc"], models["cc"]], bare)
    assert comparison.names == ("koopman", "cc", "cc2")
    with_inputs = compare_predictions(models, decays)  # rest inputs = the decays' own inputs
    assert comparison.metrics["koopman"]["mean_error_mm"] == pytest.approx(
        with_inputs.metrics["koopman"]["mean_error_mm"], rel=1e-9
    )
    summary = json.loads(json.dumps(comparison.to_dict()))
    assert set(summary["models"]["cc2"]) >= {
        "kind",
        "mean_error_mm",
        "rmse_mm",
        "nmte_percent",
        "per_trajectory",
    }
    assert len(summary["models"]["cc"]["per_trajectory"]) == 3 and summary["horizon_s"] is None


def test_clear_errors(data, models) -> None:
    _, forced = data
    with pytest.raises(ValueError, match="at least one model"):
        compare_predictions({}, forced)
    with pytest.raises(TypeError, match="single model"):
        compare_predictions(models["cc"], forced)
    with pytest.raises(TypeError, match=r"`models\['x'\]` must be a SurrogateModel"):
        compare_predictions({"x": object()}, forced)
    with pytest.raises(ValueError, match="non-empty sequence"):
        compare_predictions(models, [])
    with pytest.raises(ValueError, match="`horizon` must be None or a positive"):
        compare_predictions(models, forced, horizon=-1.0)
    with pytest.raises(ValueError, match="lacks the .* channels"):
        compare_predictions(models, [forced[1].select(TIP_CHANNELS)])
    renamed = forced[1].replace(input_names=("a", "b", "c", "d"))
    with pytest.raises(ValueError, match="must have the .* inputs"):
        compare_predictions(models, [renamed])
    other = KoopmanModel().fit([], [forced[0].slice(None, None).replace(time=2 * forced[0].time)])
    with pytest.raises(ValueError, match="share one sample rate"):
        compare_predictions({"a": models["koopman"], "b": other}, forced)
    with pytest.raises(ValueError, match="is sampled every"):
        compare_predictions({"b": other}, forced, resample=False)


def test_plot_overlays_every_model(data, models) -> None:
    _, forced = data
    comparison = compare_predictions(models, forced)
    fig, axes = plot_prediction_comparison(comparison, index=1)
    assert len(axes) == 3 and all(len(ax.lines) == 3 for ax in axes)  # measured + 2 models
    np.testing.assert_array_equal(
        axes[1].lines[2].get_ydata(), comparison.predicted["cc"][1].channels(["tip_y"])[:, 0]
    )
    from matplotlib.figure import Figure

    own = Figure().subplots()
    fig2, ax = plot_prediction_comparison(comparison, channels=("tip_z",), ax=own)
    assert ax is own and fig2 is own.figure and len(own.lines) == 3
    with pytest.raises(ValueError, match="one Axes per channel"):
        plot_prediction_comparison(comparison, ax=own)
    with pytest.raises(ValueError, match="`index` must be in"):
        plot_prediction_comparison(comparison, index=5)
    assert isinstance(comparison, PredictionComparison)


def test_a_model_behind_the_shared_path_keeps_its_kinds_colour() -> None:
    from ssmpc.models.comparison import MODEL_COLOURS, model_colour

    assert model_colour("ssm+path") == model_colour("ssm") == MODEL_COLOURS["ssm"]
    assert len({model_colour(k) for k in ("ssm+path", "koopman", "cc")}) == 3
    assert model_colour("input_path") is None  # not a kind with a colour of its own


def _main(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    import ssmpc.cli.main as cli

    monkeypatch.setattr(cli, "COMMAND_MODULES", ("ssmpc.cli.compare_commands",))
    return cli.main(argv)


def test_cli_compare_prediction(tmp_path: Path, data, models, monkeypatch, capsys) -> None:
    decays, forced = data
    dataset = write_trajectories(tmp_path / "runs.h5", decays + forced[1:])
    files = [str(save_model(tmp_path / f"{name}.npz", model)) for name, model in models.items()]
    plot = tmp_path / "fig" / "overlay.png"
    code = _main(
        [
            "compare",
            "prediction",
            "--models",
            *files,
            "--data",
            str(dataset),
            "--json",
            "--plot",
            str(plot),
            "--horizon",
            "1",
        ],
        monkeypatch,
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_trajectories"] == 1 and out["kind"] == "forced" and out["horizon_s"] == 1.0
    assert list(out["models"]) == ["koopman", "cc"]
    for name in ("koopman", "cc"):
        assert {"mean_error_mm", "rmse_mm", "nmte_percent"} <= set(out["models"][name])
    assert out["models"]["cc"]["mean_error_mm"] < 0.15 and plot.stat().st_size > 10_000
    assert (
        _main(
            ["compare", "prediction", "--models", *files, "--data", str(dataset), "--kind", "decay"],
            monkeypatch,
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "mean_error_mm" in text and "koopman" in text and "3 decay trajectories" in text
    assert (
        _main(
            ["compare", "prediction", "--models", str(tmp_path / "missing.npz"), "--data", str(dataset)],
            monkeypatch,
        )
        == 2
    )
    assert "model file not found" in capsys.readouterr().err
    assert (
        _main(
            ["compare", "prediction", "--models", *files, "--data", str(dataset), "--horizon", "0"],
            monkeypatch,
        )
        == 2
    )
    assert "--horizon must be a positive" in capsys.readouterr().err


@pytest.mark.slow
def test_real_data_open_loop_table(real_data) -> None:
    """Fit on one forced run (+ decays), predict the other, and the reverse (figures in the report)."""
    decays, forced = real_data
    for train, test in ((0, 1), (1, 0)):
        candidates = {
            "koopman": KoopmanModel().fit(decays, [forced[train]]),
            "cc": ConstantCurvatureModel().fit(decays, [forced[train]]),
        }
        comparison = compare_predictions(candidates, [forced[test]])
        for name, metrics in comparison.metrics.items():
            print(f"train run{train} -> run{test}: {name}: {metrics}")
            assert metrics["mean_error_mm"] < 1.35


def test_dropped_frames_are_interpolated_for_encoders_but_not_scored(data, models) -> None:
    _, forced = data
    z = np.array(forced[1].measurements)
    z[[2, 50, 51, 120]] = np.nan  # the first window and a restart instant are dropped frames
    dropped = forced[1].replace(measurements=z)
    comparison = compare_predictions(models, [dropped], horizon=0.5)
    clean = compare_predictions(models, forced[1:], horizon=0.5)
    for name in models:
        # sample 2 is the common start (never scored), the other three dropped frames are not scored
        assert comparison.metrics[name]["n_samples"] == clean.metrics[name]["n_samples"] - 3
        assert np.all(np.isfinite(comparison.predicted[name][0].measurements))
        # an interpolated first window costs the CC encoder some rate accuracy, nothing more
        assert comparison.metrics[name]["mean_error_mm"] < clean.metrics[name]["mean_error_mm"] + 0.1
