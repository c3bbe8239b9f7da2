"""``ssmpc tune`` writes the settings a model's MPC was tuned to; ``ssmpc track --settings`` uses them.

Also: ``ssmpc fit`` starts from the reproduce's hyper-parameters (``FIT_DEFAULTS``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ssmpc.cli.main import main
from ssmpc.closed_loop import TrackingSettings
from ssmpc.closed_loop.settings_file import (
    SETTINGS_FORMAT,
    SettingsFileError,
    file_sha256,
    read_settings,
    write_settings,
)
from ssmpc.models.defaults import FIT_DEFAULTS

GRID = '{"horizon": [10], "r_weight": [0.3, 1.0]}'


@pytest.fixture(scope="module")
def tuned(testbed_model: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("tune") / "settings.json"
    args = ["tune", "--model", str(testbed_model), "--out", str(out), "--grid", GRID, "--duration", "2"]
    assert main(args) == 0
    return out, json.loads(out.read_text())


def test_tune_writes_the_best_setting_of_the_grid_and_its_origin(testbed_model: Path, tuned) -> None:
    _, document = tuned
    assert document["format"] == SETTINGS_FORMAT and document["schema_version"] == 1
    table = document["tuning"]["table"]
    grid_rows = [row for row in table if not row.get("extension")]
    assert len(grid_rows) == 2 and {row["settings"]["r_weight"] for row in grid_rows} == {0.3, 1.0}
    best = min(table, key=lambda row: row["score"])  # extension rows (past the grid's edge) count too
    assert document["settings"] == best["settings"]
    assert document["settings"]["horizon"] == 10
    tuned_for = document["tuned_for"]
    assert tuned_for["model_sha256"] == file_sha256(testbed_model)
    assert tuned_for["design"] == "diamond_70A" and tuned_for["reference"] == "tuning_circle_3s"
    assert tuned_for["score"] == pytest.approx(best["score"])


def test_track_uses_the_settings_file_and_set_changes_it(
    testbed_model: Path, tuned, capsys: pytest.CaptureFixture[str]
) -> None:
    path, document = tuned
    capsys.readouterr()
    argv = ["track", "--model", str(testbed_model), "--reference", "circle_4s", "--duration", "2"]
    assert main([*argv, "--settings", str(path), "--set", "horizon=8", "--json", "--no-progress"]) == 0
    used = json.loads(capsys.readouterr().out)["settings"]
    assert used["horizon"] == 8  # the command line wins
    assert used["r_weight"] == document["settings"]["r_weight"]
    assert used == TrackingSettings.from_dict(document["settings"] | {"horizon": 8}).to_dict()


def test_track_warns_when_the_settings_were_tuned_for_another_model(
    testbed_model: Path, tuned, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, document = tuned
    other = tmp_path / "other.json"
    other.write_text(json.dumps(document | {"tuned_for": document["tuned_for"] | {"model_sha256": "0" * 64}}))
    argv = ["track", "--model", str(testbed_model), "--reference", "circle_4s", "--duration", "1"]
    assert main([*argv, "--settings", str(other), "--json"]) == 0
    assert "were tuned for another model file" in capsys.readouterr().err


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"format": "something-else"},
            "field `format` must be 'ssmpc.tracking-settings'; received 'something",
        ),
        (
            {"schema_version": 7},
            "field `schema_version` must be 1 (this ssmpc reads that version); received 7",
        ),
        ({"settings": [1, 2]}, "field `settings` must be an object; received [1, 2]"),
        ({"settings": {"horizont": 3}}, "field `settings`: unknown tracking setting(s) ['horizont']"),
        ({"settings": {"horizon": 0}}, "field `settings`: `horizon` must be an integer >= 1; received 0"),
    ],
)
def test_bad_settings_files_are_named_and_rejected(
    testbed_model: Path, tuned, tmp_path: Path, capsys: pytest.CaptureFixture[str], change, message
) -> None:
    _, document = tuned
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(document | change))
    with pytest.raises(SettingsFileError) as error:
        read_settings(bad)
    assert message in str(error.value) and str(bad) in str(error.value)
    capsys.readouterr()
    argv = ["track", "--model", str(testbed_model), "--reference", "circle_4s", "--settings", str(bad)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_settings_files_round_trip_and_refuse_what_is_not_one(tmp_path: Path) -> None:
    settings = TrackingSettings(
        horizon=12, r_weight=0.03, estimator="ekf", disturbance=True, u_rest=(1.0, 2.0)
    )
    path = write_settings(tmp_path / "s.json", settings, {"design": "x"}, {"table": []})
    back, tuned_for = read_settings(path)
    assert back == settings and tuned_for == {"design": "x"}
    (tmp_path / "text.json").write_text("not json")
    with pytest.raises(SettingsFileError, match="not a JSON settings file"):
        read_settings(tmp_path / "text.json")
    with pytest.raises(SettingsFileError, match="settings file not found"):
        read_settings(tmp_path / "missing.json")


def test_tune_rejects_bad_arguments(
    testbed_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    base = ["tune", "--model", str(testbed_model)]
    assert main([*base, "--out", str(tmp_path / "s.txt")]) == 2
    assert "`--out` must be a settings file ending in .json; received" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "s.json"), "--grid", '{"horizonn": [3]}']) == 2
    assert "`--grid`: unknown tuning parameter(s) ['horizonn']" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "s.json"), "--grid", "[1]"]) == 2
    assert "`--grid` must be a non-empty JSON object of lists" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()


def test_fit_starts_from_the_reproduce_hyper_parameters(
    real_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    decays = str(real_dir / "decays.npz")
    argv = ["fit", "koopman", "--decays", decays, "--out", str(tmp_path / "k.npz"), "--json"]
    assert main(argv) == 0
    config = json.loads(capsys.readouterr().out)["config"]
    assert {k: config[k] for k in FIT_DEFAULTS["koopman"]} == dict(FIT_DEFAULTS["koopman"])
    assert main([*argv, "--set", "dimension=12"]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["dimension"] == 12
