"""``ssmpc fit KIND`` and ``ssmpc predict`` on the real robot's NPZ files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import ssmpc.cli.main as cli
from ssmpc.datasets import Trajectory, write_trajectories
from ssmpc.datasets.real import real_data_path
from ssmpc.models import load_model

REAL = real_data_path()


@pytest.fixture()
def run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    # only this module's commands: the others may not be importable in every checkout
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("ssmpc.cli.model_commands",))

    def invoke(*argv: str) -> tuple[int, str, str]:
        code = cli.main([str(a) for a in argv])
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return invoke


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "real.npz"
    cli.COMMAND_MODULES, saved = ("ssmpc.cli.model_commands",), cli.COMMAND_MODULES
    try:
        code = cli.main(
            [
                "fit",
                "ssm",
                "--decays",
                str(REAL / "decays.npz"),
                "--forced",
                str(REAL / "forced.npz"),
                "--out",
                str(out),
                "--input-path",  # the SSM alone (the paper's input handling): the dead time only
                "own",
                "--set",
                "n_state=4",
                "--set",
                "order=1",
                "--set",
                "alpha=1e-6",
            ]
        )
    finally:
        cli.COMMAND_MODULES = saved
    assert code == 0
    assert load_model(out, kind="ssm").n_state_ == 4
    return out


def test_fit_json(run, tmp_path: Path) -> None:
    out = tmp_path / "m.npz"
    code, stdout, stderr = run(
        "fit",
        "ssm",
        "--decays",
        REAL / "decays.npz",
        "--forced",
        REAL / "forced.npz",
        "--out",
        out,
        "--json",
        "--input-delay",  # the lag, features and creep set are still chosen (the dead time: elsewhere)
        "0",
        "--set",
        "n_state=4",
        "--set",
        "order=cv",
        "--set",
        "order_grid=[1,2]",
        "--set",
        "alpha=1e-6",
    )
    assert code == 0, stderr
    result = json.loads(stdout)
    assert {"kind", "model", "fit_seconds", "n_decays", "n_forced", "config", "summary"} <= set(result)
    # the SSM goes behind the full shared input path by default
    assert result["kind"] == "input_path" and result["inner_kind"] == "ssm"
    assert result["n_decays"] == 10 and result["n_forced"] == 2
    config = result["config"]
    assert config["inner_config"]["n_state"] == 4 and config["inner_config"]["order_grid"] == [1, 2]
    assert (config["input_features"], config["creep_time_constants"]) == ("abs", [0.5, 3.0])
    report = result["input_delay"]
    assert report["input_path"] == "shared" and set(report["creep_scores_mm"]) == {"()", "(0.5, 3)"}
    summary = result["summary"]
    inner = summary["inner"]
    assert inner["n_chart"] == inner["n_state"] == 4 and inner["max_real_eigenvalue"] < 0
    assert summary["n_state"] == 4 + 2 * (summary["input_lag"] > 0) + summary["n_creep"]
    assert result["fit_seconds"] > 0  # speed is a benchmark figure (benchmarks/bench_fit.py), not a test
    assert load_model(out).inner_.n_chart_ == 4


def test_predict_json_whole_runs_and_horizon(run, fitted: Path, tmp_path: Path) -> None:
    code, stdout, stderr = run("predict", "--model", fitted, "--data", REAL / "forced.npz", "--json")
    assert code == 0, stderr
    whole = json.loads(stdout)
    assert {"mean_error_mm", "rmse_mm", "nmte_percent", "n_samples"} <= set(whole)
    assert whole["n_trajectories"] == 2 and whole["horizon_s"] is None
    assert whole["n_samples"] == sum(row["n_samples"] for row in whole["trajectories"])
    assert [row["name"] for row in whole["trajectories"]] == ["run0", "run1"]
    assert 0 < whole["mean_error_mm"] < 3.0 and whole["rmse_mm"] >= whole["mean_error_mm"]
    png = tmp_path / "p.png"
    code, stdout, stderr = run(
        "predict",
        "--model",
        fitted,
        "--data",
        REAL / "decays.npz",
        "--horizon",
        "0.25",
        "--json",
        "--plot",
        png,
    )
    assert code == 0, stderr
    short = json.loads(stdout)
    assert short["horizon_s"] == 0.25 and short["n_trajectories"] == 10
    assert short["mean_error_mm"] < 1.0
    assert png.stat().st_size > 10_000


def test_predict_human_output(run, fitted: Path) -> None:
    code, stdout, _ = run("predict", "--model", fitted, "--data", REAL / "decays.npz")
    assert code == 0 and "10 trajectories" in stdout and "mean error" in stdout


def test_fit_on_a_collected_style_hdf5(run, tmp_path: Path) -> None:
    """PATH may be a dataset file as written by `ssmpc collect` (HDF5), with 6 tip channels."""
    t = np.arange(0, 4, 0.01)
    names = ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")
    base = np.array([100.0, 0.0, -5.0, 99.0, 0.0, -5.0])
    decays = []
    for k, phase in enumerate((0.0, 1.0, 2.0)):
        q = 3 * np.exp(-t) * np.cos(12 * t + phase)
        shape = np.array([0.1, 1.0, 0.3 * k, 0.1, 0.9, 0.27 * k])
        decays.append(
            Trajectory(t, base + q[:, None] * shape, measurement_names=names, metadata={"kind": "decay"})
        )
    path = write_trajectories(tmp_path / "decays.h5", decays)
    code, stdout, stderr = run(
        "fit",
        "ssm",
        "--decays",
        path,
        "--out",
        tmp_path / "m.npz",
        "--json",
        "--set",
        "n_state=4",
        "--set",
        "order=1",
    )
    assert code == 0, stderr
    assert json.loads(stdout)["summary"]["measurement_names"] == list(names)
    code, stdout, stderr = run("predict", "--model", tmp_path / "m.npz", "--data", path, "--json")
    assert code == 0, stderr
    assert json.loads(stdout)["nmte_percent"] < 5.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "bogus=1"], "`--set bogus`: unknown hyper-parameter of 'ssm'"),
        (["--set", "order"], "`--set` expects KEY=VALUE; received 'order'"),
        (["--set", "order=9"], "`order` must be an integer in [1, 7]; received 9"),
        (["--set", "input_lag=0.1"], "`--set input_lag`: unknown hyper-parameter of 'ssm'"),
        (
            ["--input-path", "own", "--path-creep", "cv"],
            "`--path-creep` sets an option of the shared input path and needs `--input-path shared`; "
            "received --input-path own",
        ),
    ],
)
def test_fit_errors_are_one_line(run, tmp_path: Path, argv: list[str], message: str) -> None:
    code, stdout, stderr = run(
        "fit", "ssm", "--decays", REAL / "decays.npz", "--out", tmp_path / "m.npz", *argv
    )
    assert code == 2 and stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ssmpc: error: {message}")


def test_other_user_errors(run, fitted: Path, tmp_path: Path) -> None:
    code, _, err = run("fit", "ssm", "--decays", tmp_path / "missing.npz", "--out", tmp_path / "m.npz")
    assert code == 2 and "dataset file not found" in err
    code, _, err = run("fit", "ssm", "--decays", REAL / "decays.npz", "--out", tmp_path / "m.json")
    assert code == 2 and "`--out` must end in .npz; received 'm.json'" in err
    code, _, err = run("predict", "--model", tmp_path / "none.npz", "--data", REAL / "decays.npz")
    assert code == 2 and "model file not found" in err
    code, _, err = run("predict", "--model", fitted, "--data", REAL / "decays.npz", "--horizon", "-1")
    assert code == 2 and "`--horizon` must be a positive number of seconds; received -1.0" in err


def test_fit_with_the_shared_input_path(run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lk_path.npz"
    argv = ["fit", "koopman", "--decays", REAL / "decays.npz", "--forced", REAL / "forced.npz"]
    code, stdout, stderr = run(*argv, "--out", out, "--input-path", "shared", "--input-delay", "1", "--json")
    assert code == 0, stderr
    result = json.loads(stdout)
    assert result["kind"] == "input_path" and result["inner_kind"] == "koopman"
    report = result["input_delay"]
    assert report["input_path"] == "shared" and report["input_delay"] == 1
    assert report["input_lag"] in (0.0, 0.025, 0.05, 0.1, 0.15) and len(report["scores_mm"]) == 5
    model = load_model(out)
    assert model.kind == "input_path" and model.inner_.kind == "koopman" and model.input_delay_ == 1
    assert model.input_lag == report["input_lag"]
    with pytest.raises(SystemExit):
        run(*argv, "--out", out, "--input-path", "mine")
    err = capsys.readouterr().err
    assert "argument --input-path: invalid choice: 'mine' (choose from 'own', 'shared')" in err
