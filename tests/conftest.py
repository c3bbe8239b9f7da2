"""Fixtures shared by the test modules: the bundled real measurements, read once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ssmpc.datasets import Trajectory, load_real_data, real_data_path


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """The folder of the bundled real measurements (decays.npz, forced.npz)."""
    return real_data_path()


@pytest.fixture(scope="session")
def real_data() -> tuple[list[Trajectory], list[Trajectory]]:
    """The real decays and forced runs, resampled to the tracker rate (position channels)."""
    return load_real_data()
