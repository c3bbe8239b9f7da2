"""The top-level API: every exported name resolves, lazily, to the object of its home module."""

from __future__ import annotations

import subprocess
import sys

import pytest

import ssmpc


def test_every_exported_name_resolves_to_its_home_object() -> None:
    import importlib

    assert sorted(ssmpc.__all__) == sorted(["__version__", *ssmpc._EXPORTS])
    for name, module in ssmpc._EXPORTS.items():
        assert getattr(ssmpc, name) is getattr(importlib.import_module(module), name), name


def test_unknown_name_is_an_attribute_error_naming_it() -> None:
    with pytest.raises(AttributeError, match="module 'ssmpc' has no attribute 'SSMmodel'"):
        ssmpc.SSMmodel  # noqa: B018


def test_import_ssmpc_loads_no_heavy_dependency() -> None:
    heavy = "('mujoco', 'casadi', 'pykoop', 'scipy')"
    code = f"import sys, ssmpc; print(sorted(m for m in {heavy} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
