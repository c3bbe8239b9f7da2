"""Fixtures shared by the test modules: the bundled real measurements, read once per session."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

from ssmpc.datasets import Trajectory, load_real_data, real_data_path

# Property tests draw the same examples on every run (derived from each test's name), so the suite
# cannot fail by chance in CI: a random draw once found a bit flip in an HDF5 file's metadata that
# crashes h5py itself (test_bad_input, --hypothesis-seed=7), which no reader above it can catch.
# `pytest --hypothesis-profile=explore` draws new examples, to look for more such cases.
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("deterministic")


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """The folder of the bundled real measurements (decays.npz, forced.npz)."""
    return real_data_path()


@pytest.fixture(scope="session")
def real_data() -> tuple[list[Trajectory], list[Trajectory]]:
    """The real decays and forced runs, resampled to the tracker rate (position channels)."""
    return load_real_data()


@pytest.fixture(scope="session")
def testbed_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An SSM model file fitted on a quick collect of the default design (one-sample dead time)."""
    from ssmpc.cli.main import main
    from ssmpc.testbed.protocols import collect_all

    folder = tmp_path_factory.mktemp("testbed_model")
    collect_all("diamond_70A", folder / "data", seed=0, quick=True, plots=False, progress=False)
    path = folder / "ssm.npz"
    assert (
        main(
            [
                "fit",
                "ssm",
                "--decays",
                str(folder / "data/decays.h5"),
                "--forced",
                str(folder / "data/forced.h5"),
                "--out",
                str(path),
                "--input-delay",
                "1",
                "--set",
                "reference_encoder=embedding",
            ]
        )
        == 0
    )
    return path
