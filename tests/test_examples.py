"""The scripts in examples/ run (their --quick versions) and report sensible figures."""

from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path
from types import ModuleType

import pytest

from ssmpc import Plant

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None, f"examples/{name}.py is missing"
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_script_is_run_here() -> None:
    assert sorted(p.stem for p in EXAMPLES.glob("*.py")) == ["custom_plant", "fit_real_data", "track_testbed"]


def test_fit_real_data_example(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scores = _load("fit_real_data").main(["--quick", "--out", str(tmp_path)])
    assert sorted(scores) == ["cc", "koopman", "ssm"]
    assert all(0 < s["mean_error_mm"] < 5 for s in scores.values()), scores
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cc.npz", "koopman.npz", "ssm.npz"]
    assert "held-out decays" in capsys.readouterr().out


def test_track_testbed_example(capsys: pytest.CaptureFixture[str]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        metrics = _load("track_testbed").main(["--quick"])
    assert math.isfinite(metrics["mean_error_mm"]) and metrics["mean_error_mm"] < 10
    assert metrics["bound_violations"] == 0
    assert "mean tip error" in capsys.readouterr().out


def test_custom_plant_example() -> None:
    module = _load("custom_plant")
    plant = module.DuffingArm(noise_mm=0.0)
    missing = [name for name in [*Plant.__annotations__, "reset", "step"] if not hasattr(plant, name)]
    assert not missing, f"the custom plant lacks {missing} of ssmpc.Plant"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        metrics = module.main(["--quick"])
    # a 4 mm circle: the MPC must do clearly better than standing still (4 mm mean error)
    assert metrics["mean_error_mm"] < 2.0, metrics
