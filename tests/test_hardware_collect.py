"""``ssmpc collect`` / ``track`` through a rig (``--plant``); logs that survive a crash (issue 15)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ssmpc.cli.main import main
from ssmpc.closed_loop import ModelPlant
from ssmpc.closed_loop.rig_collect import collect_on_rig
from ssmpc.control.testing import PolynomialTestModel
from ssmpc.datasets import free_decay, read_hdf5, read_trajectories
from ssmpc.hardware import SafetyLimits, TestbedRig
from ssmpc.hardware.testing import ThreadedRig
from ssmpc.testbed.protocols import ProtocolConfig

DT = 0.025
LOWER, UPPER = np.full(4, 0.5), np.full(4, 8.0)
TINY = ProtocolConfig(
    n_decays=2,
    decay_duration_s=0.5,
    hold_s=0.25,
    n_forced=1,
    forced_duration_s=1.0,
    references=(),  # the tuning circle only
    reference_periods=1.0,
    reference_lead_in=0.25,
)
_MODEL = PolynomialTestModel().fit()


class FastRig(TestbedRig):
    """A rig class for ``--plant test_hardware_collect:FastRig``: a model plant in lock step."""

    def __init__(self, config) -> None:
        super().__init__(ModelPlant(_MODEL, DT, LOWER, UPPER))


def limits() -> SafetyLimits:
    return SafetyLimits((0.5,) * 4, (8.0,) * 4, (0.5,) * 4, max_rate_n_s=200.0)


class SentRig(TestbedRig):
    """The lock-step model rig, remembering what its actuator received."""

    def __init__(self) -> None:
        super().__init__(ModelPlant(_MODEL, DT, LOWER, UPPER))
        self.received: list[np.ndarray] = []

    def send(self, command: np.ndarray) -> np.ndarray:
        applied = super().send(command)
        self.received.append(applied.copy())
        return applied


def test_collect_on_a_rig_records_the_applied_command_and_where_each_decay_is_released(
    tmp_path: Path,
) -> None:
    rig = SentRig()
    # safety bounds above the actuator's: its own clip (8 N) changes holds of up to 0.95 * 9 N
    wide = SafetyLimits((0.5,) * 4, (9.0,) * 4, (0.5,) * 4, max_rate_n_s=200.0)
    config = dataclasses.replace(TINY, decay_fraction=(0.9, 0.95))
    result = collect_on_rig(rig, tmp_path, wide, config, runtime="simulated")
    decays = [t for path in result["files"]["decays"] for t in read_trajectories(path)]
    forced = read_trajectories(result["files"]["forced"][0])
    assert len(decays) == 2 and len(forced) == 1
    # ramp in (5 N steps), 10 hold rows, ramp out (its last row the safe command), then 21 more rows
    assert decays[0].time.size == 2 + 10 + 2 + 21 and forced[0].time.size in (41, 42)  # + ramp to rest
    assert decays[0].measurement_names == tuple(_MODEL.measurement_names_)
    assert decays[0].metadata["kind"] == "decay" and decays[0].metadata["release"] == "actuators"
    (circle_run,) = read_hdf5(tmp_path / "references" / "raw" / "tuning_circle_3s.h5")
    recorded = np.vstack([t.inputs for t in decays + forced + [circle_run]])
    np.testing.assert_array_equal(recorded, np.array(rig.received))  # what the actuator received
    assert np.max(recorded) == 8.0 and max(decays[0].metadata["hold_command"]) > 8.0  # not the request
    runtime_log = read_hdf5(tmp_path / "runtime" / "decay00.h5")[0]
    requested = runtime_log.channels([f"requested:{n}" for n in rig.input_names])
    assert np.max(requested) > 8.0 and np.array_equal(runtime_log.inputs, decays[0].inputs)
    assert np.all(runtime_log.channels(["laser_on"]) == 0)  # the laser stays off while collecting
    assert np.all(np.diff(runtime_log.channels(["frame_number"])[:, 0]) == 1)  # the tracker's own numbers
    for decay in decays:
        free = free_decay(decay)
        # the command is safe from row 13; this plant reports no feedback: `release_s` (0.1 s) later
        assert decay.metadata["released_at_s"] == pytest.approx(13 * DT + 0.1)
        assert decay.metadata["release_from"] == "actuator.release_s"
        assert free.n_samples == 35 - 17 and np.all(free.inputs == 0.5)  # from the release on
    assert np.all(np.abs(np.diff(forced[0].inputs, axis=0)) <= 200.0 * DT + 1e-9)  # rate limited
    assert rig.safe_commands == 1


def test_a_rig_whose_safety_layer_has_a_spike_guard_still_releases_every_decay(tmp_path: Path) -> None:
    rig = SentRig()
    guarded = SafetyLimits((0.5,) * 4, (8.0,) * 4, (0.5,) * 4, max_rate_n_s=200.0, spike_n=1.0)
    result = collect_on_rig(rig, tmp_path, guarded, TINY, runtime="simulated")
    assert result["runtime"]["safety_spikes_held"] == 0 and result["runtime"]["safety_rate_limited"] == 0
    for path in result["files"]["decays"]:
        (decay,) = read_trajectories(path)
        assert np.all(np.abs(np.diff(decay.inputs, axis=0)) < 1.0)  # ramps below the spike threshold
        assert np.allclose(free_decay(decay).inputs, 0.5) and np.max(decay.inputs) > 1.0


def test_models_fitted_on_rig_decays_use_them_from_the_release(tmp_path: Path) -> None:
    """The rig-data bug: a hold phase fitted as a free decay gave models that cannot predict their own
    training runs (and a rest input above the pretension)."""
    from ssmpc.models import model_class
    from ssmpc.models.prediction import training_fit_warning
    from ssmpc.testbed import TestbedPlant

    rig = TestbedRig(TestbedPlant("diamond_70A", seed=0))
    lower = tuple(float(v) for v in rig.input_lower)
    safety = SafetyLimits(lower, tuple(float(v) for v in rig.input_upper), lower)
    result = collect_on_rig(rig, tmp_path, safety, ProtocolConfig.quick(), runtime="simulated")
    decays = [t for path in result["files"]["decays"] for t in read_trajectories(path)]
    forced = [t for path in result["files"]["forced"] for t in read_trajectories(path)]
    for decay in decays:  # the testbed's load cells report the tensions: the release is measured
        assert decay.metadata["release_from"] == "feedback"
        safe_from = np.flatnonzero(np.any(decay.inputs != lower, axis=1))[-1] + 1
        letting_go = decay.metadata["released_at_s"] - decay.time[safe_from]
        assert 0.025 <= letting_go <= 0.2  # the lead screws take 60-70 ms; the tracker latency 5 ms
    model = model_class("ssm")(n_state=4, order=1, alpha=1e-3).fit(decays, forced)
    np.testing.assert_allclose(model.input_rest_, lower)  # the pretension, not the hold's mean
    errors, warning = training_fit_warning(model, forced)
    assert warning is None and errors["nmte_percent"] < 20.0
    whole = [
        d.replace(metadata={k: v for k, v in d.metadata.items() if k != "released_at_s"}) for d in decays
    ]
    bad = model_class("ssm")(n_state=4, order=1, alpha=1e-3).fit(whole, forced)
    assert np.all(bad.input_rest_ > np.asarray(lower) + 0.01)  # the hold counted as rest
    _, warning = training_fit_warning(bad, forced)
    assert warning is not None and "NMTE" in warning


def test_a_crash_mid_collection_leaves_the_runs_recorded_so_far_readable(tmp_path: Path, capsys) -> None:
    rig = ThreadedRig(ModelPlant(_MODEL, DT, LOWER, UPPER), fail_after=50)  # dies in the 2nd decay
    with pytest.raises(OSError, match="injected"):
        collect_on_rig(rig, tmp_path, limits(), TINY, runtime="wallclock")
    assert len(rig.safe_stops) == 1
    first = read_hdf5(tmp_path / "decays" / "decay00.h5")[0]
    assert first.time.size == 33 and not first.metadata.get("incomplete")
    second = read_hdf5(tmp_path / "decays" / "decay01.h5")[0]  # closed by the writer's context on the error
    assert 0 < second.time.size < 33 and "injected" in second.metadata["aborted"]
    # a fit refuses the aborted run, naming it, unless told to use it
    decays = [str(tmp_path / "decays" / f"decay0{i}.h5") for i in (0, 1)]
    fit = ["fit", "koopman", "--decays", *decays, "--out", str(tmp_path / "m.npz"), "--input-delay", "0"]
    assert main(fit) == 2
    err = capsys.readouterr().err
    assert "stopped before their end" in err and "decay01" in err and "--allow-incomplete" in err
    assert not (tmp_path / "m.npz").exists()


def test_collect_fit_tune_and_track_through_a_plant_class(tmp_path: Path, capsys) -> None:
    """The rig workflow as a user runs it: every step through `--plant`, references from the collection."""
    rig_args = ["--plant", "test_hardware_collect:FastRig", "--runtime", "simulated"]
    data = tmp_path / "rig"
    assert main(["collect", *rig_args, "--out", str(data), "--quick", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"] == {"decays": 4, "forced": 2, "references": 7}  # the tuning circle + 6
    assert read_trajectories(summary["files"]["forced"][1])[0].time.size >= 200
    collection = json.loads((data / "collection.json").read_text())
    assert collection["workspace"]["channels"] == list(_MODEL.measurement_names_)
    (circle,) = read_trajectories(data / "references" / "circle_2s.h5")
    assert circle.time.size == 80 and circle.metadata["period_s"] == 2.0  # one period, measured
    decays = sorted(str(p) for p in (data / "decays").glob("*.h5"))
    forced = sorted(str(p) for p in (data / "forced").glob("*.h5"))
    fit = ["fit", "koopman", "--decays", *decays, "--forced", *forced, "--input-delay", "0"]
    assert main(fit + ["--out", str(tmp_path / "model.npz"), "--json"]) == 0  # fit reads what collect wrote
    fitted = json.loads(capsys.readouterr().out)
    assert fitted["decays_cut_at_release"] == 4  # every rig decay from its release on
    assert fitted["training_forced_errors"]["n_samples"] > 0 and isinstance(fitted["warnings"], list)
    model = ["--model", str(tmp_path / "model.npz")]
    grid = '{"r_weight": [0.01, 0.1], "cost": ["tip"]}'
    settings = tmp_path / "settings.json"
    tune = ["tune", *model, *rig_args, "--data", str(data), "--grid", grid, "--duration", "2"]
    assert main(tune + ["--settle", "0", "--out", str(settings), "--json"]) == 0
    tuned = json.loads(capsys.readouterr().out)
    assert tuned["reference"] == "tuning_circle_3s" and tuned["data"] == str(data)
    assert tuned["settings"]["cost"] == "tip" and tuned["settings"]["r_weight"] > 0 and settings.is_file()
    track = ["track", *model, *rig_args, "--data", str(data), "--settings", str(settings)]
    code = main(
        track + ["--reference", "circle_2s", "--duration", "2", "--out", str(tmp_path / "log.h5"), "--json"]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    figures = json.loads(out.out)
    assert figures["frames_used_twice"] == 0 and figures["safety_stop_reason"] == "end of run"
    assert figures["measured_mean_error_mm"] < 5.0
    assert read_hdf5(tmp_path / "log.h5")[0].time.size == 80
    assert read_hdf5(tmp_path / "log.runtime.h5")[0].time.size == 80


class CountingRig(FastRig):
    """FastRig that counts every command any instance was sent."""

    sent = 0

    def send(self, command: np.ndarray) -> np.ndarray:
        CountingRig.sent += 1
        return super().send(command)


def test_a_testbed_reference_or_one_outside_the_workspace_is_refused_before_anything_moves(
    tmp_path: Path, capsys
) -> None:
    from ssmpc.datasets import write_hdf5

    rig_args = ["--plant", "test_hardware_collect:CountingRig", "--runtime", "simulated"]
    data = tmp_path / "rig"
    assert (
        main(
            [
                "collect",
                "--plant",
                "test_hardware_collect:FastRig",
                "--runtime",
                "simulated",
                "--out",
                str(data),
                "--quick",
                "--json",
            ]
        )
        == 0
    )
    decays = sorted(str(p) for p in (data / "decays").glob("*.h5"))
    forced = sorted(str(p) for p in (data / "forced").glob("*.h5"))
    fit = ["fit", "koopman", "--decays", *decays, "--forced", *forced, "--input-delay", "0"]
    assert main(fit + ["--out", str(tmp_path / "model.npz"), "--json"]) == 0
    capsys.readouterr()
    CountingRig.sent = 0
    track = ["track", "--model", str(tmp_path / "model.npz"), *rig_args, "--duration", "1"]
    assert main(track + ["--reference", "circle_4s"]) == 2  # a testbed name, no collection
    assert "names a reference of the testbed" in capsys.readouterr().err
    assert main(track + ["--reference", "circle_4s", "--data", str(data), "--json"]) == 0
    capsys.readouterr()
    moved = CountingRig.sent
    assert moved > 0
    (circle,) = read_trajectories(data / "references" / "circle_4s.h5")
    far = circle.replace(measurements=circle.measurements + np.array([0.0, 40.0, 0.0] * 2))
    write_hdf5(tmp_path / "far.h5", [far])
    assert main(track + ["--reference", str(tmp_path / "far.h5"), "--data", str(data)]) == 2
    err = capsys.readouterr().err
    assert "leaves the workspace measured during the collection" in err and "tip_y" in err
    assert CountingRig.sent == moved  # nothing was sent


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
