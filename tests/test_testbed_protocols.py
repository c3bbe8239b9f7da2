"""Data protocols, references and the testbed CLI commands."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ssmpc.cli.main import main
from ssmpc.datasets import read_dataset_metadata, read_trajectories, write_trajectories
from ssmpc.testbed import REFERENCE_NAMES, TestbedPlant, load_reference
from ssmpc.testbed.design import load_design, resolve_design
from ssmpc.testbed.protocols import (
    ProtocolConfig,
    collect_decays,
    collect_forced,
    decay_pushes,
    decay_tensions,
)
from ssmpc.testbed.references import ReferenceSpec, generate_reference, lujan_phase, reference_spec

SMALL = ProtocolConfig(n_decays=3, decay_duration_s=1.0, hold_s=0.5, n_forced=2, forced_duration_s=2.0)


def test_protocol_config_validation():
    with pytest.raises(ValueError, match="n_decays"):
        ProtocolConfig(n_decays=-1)
    with pytest.raises(ValueError, match="decay_fraction"):
        ProtocolConfig(decay_fraction=(0.5, 0.2))
    with pytest.raises(ValueError, match="references"):
        ProtocolConfig(references=("circle_3s",))
    with pytest.raises(ValueError, match="decay_release.*'finger'"):
        ProtocolConfig(decay_release="finger")
    with pytest.raises(ValueError, match="decay_deflection_mm"):
        ProtocolConfig(decay_deflection_mm=(0.0, 5.0))


def test_decay_holds_are_distinct_and_within_limits():
    holds = decay_tensions("diamond_70A", 18, seed=0)
    assert holds.shape == (18, 4)
    assert len({tuple(np.round(h, 6)) for h in holds}) == 18
    assert np.all(holds >= 0.3) and np.all(holds <= 1.5)
    # Each hold pulls at most one cable of each opposed pair.
    assert np.all(np.minimum(holds[:, 0], holds[:, 1]) == pytest.approx(0.3))
    assert np.all(np.minimum(holds[:, 2], holds[:, 3]) == pytest.approx(0.3))


def test_decays_are_released_and_deterministic():
    first = collect_decays("diamond_70A", seed=7, config=SMALL, progress=False)
    again = collect_decays("diamond_70A", seed=7, config=SMALL, progress=False)
    assert len(first) == 3
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.measurements, b.measurements)
    decay = first[1]
    assert decay.measurement_names == TestbedPlant.measurement_names
    assert decay.metadata["kind"] == "decay" and decay.metadata["seed"] == 7
    assert decay.sample_period == pytest.approx(0.025)
    np.testing.assert_allclose(decay.inputs, 0.3)  # the cables stay at pretension
    assert decay.metadata["release"] == "hand" and decay.metadata["released_at_s"] == pytest.approx(-0.05)
    rest = TestbedPlant("diamond_70A").true_measurement()[:3]
    held = np.linalg.norm(np.subtract(decay.metadata["held_tip_mm"], rest))
    assert 5.0 < held < 14.0  # like the real decays' 6-12.5 mm
    tip = decay.tip[np.all(np.isfinite(decay.tip), axis=1)]
    assert np.linalg.norm(tip[-1] - rest) < 0.5 * held  # it decays
    # released by hand, the record starts in free motion: the tip already moves between the first
    # two frames (a cable release would still hold it while the lead screws let go)
    assert np.linalg.norm(tip[1] - tip[0]) > 0.05


def test_hand_pushes_span_directions_and_the_deflection_range():
    plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0)
    pushes = decay_pushes(plant, 18, seed=0)
    assert pushes.shape == (18, 3) and np.all(pushes[:, 0] == 0.0)  # transverse
    angles = np.sort(np.arctan2(pushes[:, 2], pushes[:, 1]))
    assert np.max(np.diff(np.r_[angles, angles[0] + 2 * np.pi])) < 2 * np.pi / 18 + 0.31
    sizes = np.linalg.norm(pushes, axis=1)
    assert sizes.max() / sizes.min() == pytest.approx(2.0, rel=1e-6)  # 7.5 to 15 mm nominal
    rest = plant.true_measurement()[:3]
    plant.push_tip(pushes[0])
    plant.settle(plant.input_lower, 0.5, damping_scale=8.0)
    deflection = np.linalg.norm(plant.true_measurement()[:3] - rest)
    assert 0.7 * 7.5 < deflection < 7.5 * 1.05  # the stiffening makes it somewhat smaller
    plant.push_tip(None)
    plant.settle(plant.input_lower, 2.5)
    assert np.linalg.norm(plant.true_measurement()[:3] - rest) < 0.3


def test_push_tip_rejects_bad_forces():
    plant = TestbedPlant("diamond_70A")
    with pytest.raises(ValueError, match="force_n"):
        plant.push_tip(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="force_n"):
        plant.push_tip(np.ones(2))


def test_cable_release_is_still_available():
    config = dataclasses.replace(SMALL, n_decays=2, decay_release="cables")
    decays = collect_decays("diamond_70A", seed=3, config=config, progress=False)
    assert decays[0].metadata["release"] == "cables" and "hold_tensions_n" in decays[0].metadata
    assert decays[0].metadata["released_at_s"] == 0.0


def test_forced_runs_cover_both_excitations_and_the_tension_range():
    runs = collect_forced("diamond_70A", seed=1, config=SMALL, progress=False)
    assert [r.metadata["excitation"] for r in runs] == ["periodic", "random"]
    for run in runs:
        assert run.inputs.shape == (80, 4)
        assert np.all(run.inputs >= 0.3 - 1e-12) and np.all(run.inputs <= 1.5 + 1e-12)
        assert np.ptp(run.inputs[:, 0] - run.inputs[:, 1]) > 0.3
        assert np.nanmax(np.ptp(run.tip[:, 1:], axis=0)) > 3.0  # the tip moves several mm


def test_lujan_phase_is_monotone_periodic():
    t = np.linspace(0, 8, 801)
    phase = lujan_phase(t, 4.0, n=2)
    assert np.all(np.diff(phase) > 0)
    assert phase[400] == pytest.approx(2 * np.pi, abs=1e-9) and phase[-1] == pytest.approx(
        4 * np.pi, abs=1e-9
    )
    # Slow near end-exhale (tau = 0), fast mid-cycle.
    assert (phase[5] - phase[0]) < 0.5 * (phase[205] - phase[200])


def test_reference_is_reachable_and_periodic():
    spec = ReferenceSpec(name="circle_2s", shape="circle", period_s=2.0, periods=2.0)
    reference = generate_reference(spec, "diamond_70A")
    assert reference.metadata["name"] == "circle_2s" and reference.metadata["period_s"] == 2.0
    assert reference.measurements.shape == (160, 6) and reference.inputs.shape == (160, 4)
    one, two = reference.measurements[:80], reference.measurements[80:]
    size = np.ptp(one[:, 1:3], axis=0)
    assert np.all(size > 3.0)  # a few mm of tip motion in y and z
    assert np.max(np.abs(one - two)) < 0.1 * size.max()  # periodic after the lead-in
    with pytest.raises(ValueError, match="unknown reference"):
        reference_spec("circle_3s")


def test_load_reference_by_name_and_path(tmp_path):
    assert len(REFERENCE_NAMES) == 6
    by_name = load_reference("figure8_2s", "diamond_70A")
    assert by_name.metadata["shape"] == "figure8"
    path = tmp_path / "refs.h5"
    other = by_name.replace(metadata=dict(by_name.metadata, name="other"))
    write_trajectories(path, [by_name, other])
    np.testing.assert_array_equal(load_reference(f"{path}::figure8_2s").measurements, by_name.measurements)
    assert load_reference(path, name="other").metadata["name"] == "other"
    with pytest.raises(ValueError, match="pass `name`"):
        load_reference(path)
    with pytest.raises(ValueError, match="neither a name"):
        load_reference(tmp_path / "missing.h5")


def test_cli_collect_quick_writes_datasets_and_plots(tmp_path, capsys):
    out = tmp_path / "data"
    code = main(
        [
            "collect",
            "--design",
            "diamond_70A",
            "--out",
            str(out),
            "--quick",
            "--plots",
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"] == {"decays": 4, "forced": 2, "references": 6}
    assert summary["wall_time_s"] > 0  # speed is measured by benchmarks/bench_testbed.py
    for name in (
        "decays.h5",
        "forced.h5",
        "references.h5",
        "design.toml",
        "decays.png",
        "references.png",
        "render.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert load_design(out / "design.toml") == resolve_design("diamond_70A")
    decays = read_trajectories(out / "decays.h5")
    assert len(decays) == 4 and decays[0].metadata["design"] == "diamond_70A"
    assert decays[0].metadata["release"] == "hand"
    assert read_dataset_metadata(out / "decays.h5")["quick"] is True
    references = read_trajectories(out / "references.h5")
    assert sorted(r.metadata["name"] for r in references) == sorted(REFERENCE_NAMES)
    assert load_reference(f"{out / 'references.h5'}::circle_8s").metadata["period_s"] == 8.0


def test_cli_collect_with_cable_release(tmp_path):
    out = tmp_path / "cables"
    assert (
        main(
            [
                "collect",
                "--design",
                "diamond_70A",
                "--out",
                str(out),
                "--quick",
                "--decay-release",
                "cables",
                "--no-progress",
            ]
        )
        == 0
    )
    decays = read_trajectories(out / "decays.h5")
    assert {d.metadata["release"] for d in decays} == {"cables"}
    assert read_dataset_metadata(out / "decays.h5")["protocol"]["decay_release"] == "cables"
    with pytest.raises(SystemExit) as exit_info:  # a usage error: one line, exit code 2
        main(["collect", "--design", "diamond_70A", "--out", str(out), "--decay-release", "foot"])
    assert exit_info.value.code == 2


def test_cli_designs_and_errors(capsys, tmp_path):
    assert main(["designs", "--json"]) == 0
    names = [d["name"] for d in json.loads(capsys.readouterr().out)["designs"]]
    assert {"diamond_70A", "rectangular_70A", "diamond_90A"} <= set(names)
    assert main(["collect", "--design", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown design 'nope'" in capsys.readouterr().err
    assert main(["testbed", "characterize"]) == 2
    assert "--design" in capsys.readouterr().err


@pytest.mark.slow
def test_full_collect_sizes_and_wall_time(tmp_path):
    from ssmpc.testbed.protocols import collect_all

    summary = collect_all("diamond_70A", tmp_path, seed=0, progress=False)
    assert summary["counts"] == {"decays": 18, "forced": 8, "references": 6}
    forced = read_trajectories(tmp_path / "forced.h5")
    assert sum(f.duration for f in forced) > 100.0  # enough to regress a control matrix
    assert sorted({f.metadata["amplitude"] for f in forced}) == [0.25, 0.5, 0.75, 1.0]
    assert summary["wall_time_s"] > 0  # speed is measured by benchmarks/bench_testbed.py


def test_forced_co_contraction_decorrelates_a_pairs_sum_from_its_difference():
    from ssmpc.testbed import TestbedPlant
    from ssmpc.testbed.protocols import ProtocolConfig, forced_tensions

    plant = TestbedPlant("diamond_70A", seed=0)
    time = np.arange(600) * plant.sample_period

    def sum_difference_correlation(co: float) -> float:
        tensions, _ = forced_tensions(plant, 1, time, 0.5, 0, 2.0, co)
        assert np.all(tensions >= plant.input_lower) and np.all(tensions <= plant.input_upper)
        pair_sum = tensions[:, 0] + tensions[:, 1]
        return float(np.corrcoef(pair_sum, np.abs(tensions[:, 0] - tensions[:, 1]))[0, 1])

    assert sum_difference_correlation(0.0) > 0.6
    assert sum_difference_correlation(0.8) < 0.5 * sum_difference_correlation(0.0)
    with pytest.raises(ValueError, match=r"`forced_co_contraction` must be a number in \[0, 1\]; received 2"):
        ProtocolConfig(forced_co_contraction=2)
