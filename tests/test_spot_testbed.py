"""cost="spot" on the MuJoCo testbed, end to end (slow: a quick collect and an SSM fit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmpc.closed_loop import TrackingSettings
from ssmpc.models import load_model
from ssmpc.results.spot import run_laser_spot
from ssmpc.testbed import TestbedPlant


@pytest.fixture(scope="module")
def quick_ssm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ssmpc.cli.main import main
    from ssmpc.testbed.protocols import collect_all

    folder = tmp_path_factory.mktemp("spot")
    collect_all("diamond_70A", folder / "data", seed=0, quick=True, plots=False, progress=False)
    path = folder / "ssm.npz"
    args = [
        "fit",
        "ssm",
        "--decays",
        str(folder / "data/decays.h5"),
        "--forced",
        str(folder / "data/forced.h5"),
    ]
    args += ["--out", str(path), "--input-delay", "1", "--set", "reference_encoder=embedding"]
    assert main(args) == 0
    return path


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["known", "predicted"])
def test_spot_cost_beats_no_compensation_on_the_testbed(quick_ssm: Path, mode: str) -> None:
    model = load_model(quick_ssm)
    settings = TrackingSettings(cost="spot", r_weight=0.1, estimator="ekf", disturbance=True)
    out = run_laser_spot(
        TestbedPlant("diamond_70A", seed=1),
        model,
        settings,
        5.0,
        seed=1,
        motion_seed=1,
        mode=mode,
        time_offset_s=12.0,
    )
    assert out["hit_fraction"] == 1.0 and out["tip"]["bound_violations"] == 0
    assert out["mean_error_mm"] < 0.5 * out["uncompensated"]["mean_error_mm"]
    assert np.isfinite(out["measured_mean_error_mm"])
