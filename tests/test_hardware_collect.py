"""``ssmpc collect`` / ``track`` through a rig (``--plant``); logs that survive a crash (issue 15)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ssmpc.cli.main import main
from ssmpc.closed_loop import ModelPlant
from ssmpc.closed_loop.rig_collect import collect_on_rig
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import read_hdf5, read_trajectories
from ssmpc.hardware import SafetyLimits, TestbedRig
from ssmpc.hardware.testing import ThreadedRig
from ssmpc.testbed.protocols import ProtocolConfig

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)
TINY = ProtocolConfig(n_decays=2, decay_duration_s=0.5, hold_s=0.25, n_forced=1, forced_duration_s=1.0)
_MODEL = PolynomialTestModel().fit()


class FastRig(TestbedRig):
    """A rig class for ``--plant test_hardware_collect:FastRig``: a model plant in lock step."""

    def __init__(self, config) -> None:
        super().__init__(ModelPlant(_MODEL, DT, LOWER, UPPER))


def limits() -> SafetyLimits:
    return SafetyLimits((0.5,) * 4, (8.0,) * 4, (0.5,) * 4, max_rate_n_s=200.0)


def test_collect_on_a_rig_writes_what_fit_reads(tmp_path: Path) -> None:
    rig = TestbedRig(ModelPlant(_MODEL, DT, LOWER, UPPER))
    result = collect_on_rig(rig, tmp_path, limits(), TINY, runtime="simulated")
    decays = [t for path in result["files"]["decays"] for t in read_trajectories(path)]
    forced = read_trajectories(result["files"]["forced"][0])
    assert len(decays) == 2 and len(forced) == 1
    assert decays[0].time.size == 10 + 21 and forced[0].time.size == 40
    assert decays[0].measurement_names == tuple(_MODEL.measurement_names_)
    assert decays[0].metadata["kind"] == "decay" and decays[0].metadata["release"] == "actuators"
    held, released = decays[0].inputs[5], decays[0].inputs[-1]
    assert np.all(held > 0.5) and np.allclose(released, 0.5)  # hold, then the safe command
    assert np.all(np.abs(np.diff(forced[0].inputs, axis=0)) <= 200.0 * DT + 1e-9)  # rate limited
    assert rig.safe_commands == 1


def test_a_crash_mid_collection_leaves_the_runs_recorded_so_far_readable(tmp_path: Path) -> None:
    rig = ThreadedRig(ModelPlant(_MODEL, DT, LOWER, UPPER), fail_after=50)  # dies in the 2nd decay
    with pytest.raises(OSError, match="injected"):
        collect_on_rig(rig, tmp_path, limits(), TINY, runtime="wallclock")
    assert len(rig.safe_stops) == 1
    first = read_hdf5(tmp_path / "decays" / "decay00.h5")[0]
    assert first.time.size == 31 and not first.metadata.get("incomplete")
    second = read_hdf5(tmp_path / "decays" / "decay01.h5")[0]  # closed by the writer's context on the error
    assert 0 < second.time.size < 31


def test_collect_and_track_commands_through_a_plant_class(tmp_path: Path, capsys) -> None:

    code = main(
        [
            "collect",
            "--plant",
            "test_hardware_collect:FastRig",
            "--runtime",
            "simulated",
            "--out",
            str(tmp_path / "rig"),
            "--quick",
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"] == {"decays": 4, "forced": 2}
    assert read_trajectories(summary["files"]["forced"][1])[0].time.size == 200
    decays = sorted(str(p) for p in (tmp_path / "rig" / "decays").glob("*.h5"))
    forced = sorted(str(p) for p in (tmp_path / "rig" / "forced").glob("*.h5"))
    fit = ["fit", "koopman", "--decays", *decays, "--forced", *forced, "--input-delay", "0"]
    assert main(fit + ["--out", str(tmp_path / "model.npz"), "--json"]) == 0  # fit reads what collect wrote
    capsys.readouterr()
    reference = tmp_path / "rig" / "forced" / "forced00.h5"
    code = main(
        [
            "track",
            "--model",
            str(tmp_path / "model.npz"),
            "--plant",
            "test_hardware_collect:FastRig",
            "--runtime",
            "simulated",
            "--reference",
            str(reference),
            "--duration",
            "2",
            "--out",
            str(tmp_path / "log.h5"),
            "--json",
        ]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    figures = json.loads(out.out)
    assert figures["frames_used_twice"] == 0 and figures["safety_stop_reason"] == "end of run"
    assert read_hdf5(tmp_path / "log.h5")[0].time.size == 80
    assert read_hdf5(tmp_path / "log.runtime.h5")[0].time.size == 80


def test_a_rig_whose_inputs_do_not_match_the_model_is_refused_before_it_opens() -> None:
    import argparse

    from ssmpc.cli.common import CommandError
    from ssmpc.cli.rig_commands import build_rig

    class RealModel:
        kind = "ssm"
        measurement_names_ = tuple(_MODEL.measurement_names_)
        input_names_ = ("y_motor_cmd", "z_motor_cmd")

    args = argparse.Namespace(plant="test_hardware_collect:FastRig", config=None, design=None)
    with pytest.raises(CommandError, match=r"the actuator's inputs \['cable_0', .*\] must match"):
        build_rig(args, RealModel())
