"""Tracker-to-robot registration (issue 24): fitted from point pairs, applied to every tool pose."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ssmpc.cli.main import main
from ssmpc.hardware.config import load_hardware_config
from ssmpc.hardware.registration import fit_registration, load_registration

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hardware_rig.toml"
TRUE_R = Rotation.from_euler("xyz", [20.0, -35.0, 110.0], degrees=True).as_matrix()
TRUE_T = np.array([250.0, -40.0, 120.0])


def _points(n: int = 8, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    tracker = rng.uniform(-80, 80, (n, 3))
    return tracker, tracker @ TRUE_R.T + TRUE_T + noise * rng.normal(size=(n, 3))


def test_the_fit_recovers_the_transform_and_reports_its_residuals() -> None:
    tracker, robot = _points(noise=0.0)
    exact = fit_registration(tracker, robot)
    np.testing.assert_allclose(exact.rotation, TRUE_R, atol=1e-10)
    np.testing.assert_allclose(exact.translation, TRUE_T, atol=1e-8)
    assert exact.fre_mm < 1e-9
    noisy = fit_registration(*_points(n=12, noise=0.2))
    assert 0.05 < noisy.fre_mm < 0.4 and noisy.max_residual_mm >= noisy.fre_mm
    assert np.linalg.det(noisy.rotation) == pytest.approx(1.0)  # a rotation, never a reflection


def test_degenerate_point_sets_are_refused() -> None:
    line = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    with pytest.raises(ValueError, match="on one line"):
        fit_registration(line, line + 1)
    with pytest.raises(ValueError, match="at least 3"):
        fit_registration(line[:2], line[:2])


def test_register_command_and_a_config_that_uses_it_from_another_folder(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    tracker, robot = _points(noise=0.1)
    points = tmp_path / "points.csv"
    with points.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["tracker_x", "tracker_y", "tracker_z", "robot_x", "robot_y", "robot_z"])
        writer.writerows(np.hstack([tracker, robot]).round(6).tolist())
    rig = tmp_path / "rig"
    rig.mkdir()
    assert (
        main(["rig", "register", "--points", str(points), "--out", str(rig / "registration.json"), "--json"])
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert result["n_points"] == 8 and result["fre_mm"] < 0.2
    config_text = EXAMPLE.read_text().replace(
        'rest_pose = "first"', 'rest_pose = "first"\nregistration = "registration.json"'
    )
    (rig / "hw.toml").write_text(config_text)
    monkeypatch.chdir(tmp_path)  # the file is found beside the configuration, not in the working folder
    config = load_hardware_config(rig / "hw.toml")
    registration = load_registration(config.tracker["registration"])
    pose = np.eye(4)
    pose[:3, 3] = tracker[0]
    np.testing.assert_allclose(registration.apply(pose)[:3, 3], robot[0], atol=0.5)
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z\n1,2,3\n")
    assert main(["rig", "register", "--points", str(bad), "--out", str(tmp_path / "r.json")]) == 2
    assert "columns ['tracker_x'" in capsys.readouterr().err


def test_the_ndi_adapter_reports_poses_in_the_robots_frame(tmp_path: Path) -> None:
    import copy
    import tomllib

    from ssmpc.hardware.config import parse_hardware_config
    from ssmpc.hardware.ndi import NDIAuroraTracker

    registration = fit_registration(*_points())
    path = tmp_path / "registration.json"
    path.write_text(json.dumps(registration.to_dict()))
    tip = np.array([10.0, -5.0, 30.0])
    coil = np.eye(4)
    coil[:3, 3] = tip
    tissue = np.eye(4)
    tissue[:3, 3] = [0.0, 0.0, 100.0]

    class Device:
        number = 0

        def get_frame(self):
            self.number += 1
            return [1, 2], [0.0, 0.0], [self.number] * 2, [coil, tissue], [0.1, 0.1]

    values = copy.deepcopy(tomllib.loads(EXAMPLE.read_text()))
    values["tracker"] |= {"rest_pose": "none", "registration": str(path), "tissue_tool": 1, "poll_hz": 1000.0}
    tracker = NDIAuroraTracker(parse_hardware_config(values, "hw.toml"), device=Device())
    tracker.configure()
    tracker.activate()
    try:
        frame = tracker.wait_frames(0, 1.0)[0]
    finally:
        tracker.deactivate()
    np.testing.assert_allclose(frame.measurement, TRUE_R @ tip + TRUE_T, atol=1e-8)
    np.testing.assert_allclose(frame.tissue_position, TRUE_R @ [0.0, 0.0, 100.0] + TRUE_T, atol=1e-8)


def test_points_nearly_on_one_line_far_from_the_origin_are_refused() -> None:
    rng = np.random.default_rng(1)
    along = np.linspace(0.0, 100.0, 5)
    tracker = np.column_stack([500.0 + along, 500.0 + 0.01 * rng.normal(size=5), 500.0 * np.ones(5)])
    with pytest.raises(ValueError, match="nearly\\) on one line"):
        fit_registration(tracker, tracker @ TRUE_R.T + TRUE_T)
