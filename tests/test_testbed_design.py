"""Designs: built-in files, validation errors, TOML round trip, user design files."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.testbed.design import (
    Design,
    DesignError,
    design_to_toml,
    gent_youngs_modulus_mpa,
    list_designs,
    load_design,
    resolve_design,
)


def test_builtin_designs_load_and_follow_the_paper():
    names = set(list_designs())
    assert {"diamond_70A", "rectangular_70A", "diamond_90A"} <= names
    main = resolve_design("diamond_70A")
    g = main.geometry
    assert (g.outer_diameter_mm, g.lumen_diameter_mm, g.bending_length_mm, g.notch_count) == (
        14.0,
        8.4,
        94.0,
        13,
    )
    assert g.cable_hole_diameter_mm == 1.2
    assert main.notch_pitch_mm == pytest.approx(94.0 / 13.0)
    assert "11" in main.calibration_notes and "fit" in main.calibration_notes  # the pitch note
    assert resolve_design("rectangular_70A").geometry.notch_shape == "rectangular"
    assert resolve_design("diamond_90A").material.modulus_mpa > 3.5 * main.material.modulus_mpa


def test_gent_relation():
    assert gent_youngs_modulus_mpa(70) == pytest.approx(5.5, abs=0.05)
    assert gent_youngs_modulus_mpa(90) == pytest.approx(20.8, abs=0.1)
    with pytest.raises(DesignError, match="shore_a"):
        gent_youngs_modulus_mpa(100)


def test_toml_round_trip(tmp_path):
    design = resolve_design("diamond_70A")
    path = tmp_path / "copy.toml"
    path.write_text(design_to_toml(design))
    assert load_design(path) == design
    assert Design.from_dict(design.to_dict()) == design


def _data():
    return resolve_design("diamond_70A").to_dict()


def test_unknown_keys_are_rejected_by_name():
    data = _data()
    data["geometry"]["notch_cout"] = 12
    with pytest.raises(DesignError, match="geometry.notch_cout"):
        Design.from_dict(data)
    data = _data()
    data["colour"] = "red"
    with pytest.raises(DesignError, match="colour"):
        Design.from_dict(data)


@pytest.mark.parametrize(
    ("table", "key", "value", "message"),
    [
        ("geometry", "notch_count", 12.5, "geometry.notch_count.*integer.*12.5"),
        ("geometry", "outer_diameter_mm", "14", r"geometry.outer_diameter_mm.*number.*'14'"),
        ("geometry", "notch_shape", "round", r"geometry.notch_shape.*one of.*'round'"),
        ("sensor", "dropout_probability", 0.9, r"sensor.dropout_probability.*<= 0.5.*0.9"),
        ("simulation", "timestep_s", 1e-3, r"simulation.timestep_s.*<= 0.0005"),
        ("mounting", "gravity_m_s2", [0, -9.81], r"mounting.gravity_m_s2.*3 numbers"),
        ("actuation", "max_tension_n", 0.2, r"pretension_n.*< max_tension_n"),
        ("geometry", "lumen_diameter_mm", 15.0, r"lumen_diameter_mm.*< outer_diameter_mm"),
        ("geometry", "notch_length_mm", 9.0, r"notch_length_mm.*pitch"),
    ],
)
def test_wrong_values_name_field_expected_and_received(table, key, value, message):
    data = _data()
    data[table][key] = value
    with pytest.raises(DesignError, match=message):
        Design.from_dict(data)


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[geometry]\nnotch_count = = 3\n")
    with pytest.raises(DesignError, match="bad.toml.*TOML"):
        load_design(bad)
    with pytest.raises(FileNotFoundError):
        resolve_design(tmp_path / "missing.toml")
    with pytest.raises(DesignError, match="unknown design 'nope'"):
        resolve_design("nope")


def test_partial_user_design_file_takes_defaults(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\n[material]\nshore_a = 80.0\n[payload]\nmass_g = 20.0\n')
    design = resolve_design(str(path))
    assert design.name == "mine"
    assert design.material.modulus_mpa == pytest.approx(gent_youngs_modulus_mpa(80.0))
    assert design.payload.mass_g == 20.0
    assert design.geometry.notch_count == 13


@settings(max_examples=40, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True))
def test_noise_validation_property(value):
    data = _data()
    data["sensor"]["noise_mm"] = value
    if math.isfinite(value) and 0.0 <= value <= 100.0:
        assert Design.from_dict(data).sensor.noise_mm == value
    else:
        with pytest.raises(DesignError, match="sensor.noise_mm"):
            Design.from_dict(data)


def test_replace_merges_tables():
    design = resolve_design("diamond_70A").replace(sensor={"noise_mm": 0.0})
    assert design.sensor.noise_mm == 0.0
    assert design.sensor.rate_hz == 40.0
