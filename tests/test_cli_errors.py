"""The CLI on bad arguments and bad files: one line ``ssmpc: error: ...``, exit status 2, no traceback."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ssmpc.cli.main as cli
from ssmpc.cli.common import OneLineArgumentParser
from ssmpc.datasets import Trajectory, write_hdf5
from ssmpc.models import save_model
from ssmpc.models.koopman import KoopmanModel

TIP = ("tip_x", "tip_y", "tip_z")


def _trajectory(n: int = 80, inputs: bool = True, channels: tuple[str, ...] = TIP) -> Trajectory:
    t = np.arange(n) * 0.025
    y = np.column_stack([np.exp(-t) * np.cos(5 * t + i) for i in range(len(channels))])
    u = np.random.default_rng(0).uniform(0.3, 1.0, (n, 2)) if inputs else None
    return Trajectory(t, y, u, channels, ("tension_y", "tension_z") if inputs else ())


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli_errors")
    out = {
        "decays": write_hdf5(root / "decays.h5", [_trajectory(inputs=False)]),
        "forced": write_hdf5(root / "forced.h5", [_trajectory()]),
        "two_channels": write_hdf5(root / "two.h5", [_trajectory(channels=("tip_x", "tip_y"))]),
        "empty": write_hdf5(root / "empty.h5", []),
        "model": save_model(
            root / "k.npz", KoopmanModel(basis="none").fit([_trajectory(inputs=False)], [_trajectory()])
        ),
    }
    data = out["decays"].read_bytes()
    (root / "truncated.h5").write_bytes(data[: len(data) // 2])
    (root / "not_a_model.npz").write_bytes(data)  # an HDF5 file under a model's name
    model = out["model"].read_bytes()
    (root / "truncated.npz").write_bytes(model[: len(model) // 2])
    (root / "bad.toml").write_text('name = "x"\n[geometry]\nnotch_count = 2.5\n')
    (root / "garbage.toml").write_bytes(b"\xff\xfe\x00")
    (root / "unknown.toml").write_text('name = "x"\n[geometry]\nnotch_cuont = 3\n')
    np.savez(root / "flat.npz", decay00_t=np.arange(6.0), decay00_pose=np.zeros((6, 7)))
    (root / "bad.csv").write_text("time,tip_x\n0,1\n0,2\n")
    for name in ("truncated.h5", "not_a_model.npz", "truncated.npz", "bad.toml", "garbage.toml"):
        out[Path(name).stem + Path(name).suffix.replace(".", "_")] = root / name
    out.update(
        unknown_toml=root / "unknown.toml", flat=root / "flat.npz", bad_csv=root / "bad.csv", root=root
    )
    return out


def _run_in_process(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _one_line(code: int, err: str, match: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("ssmpc: error: "), err
    assert "Traceback" not in err
    assert match in lines[0], lines[0]


CASES = [
    (["fit", "ssm", "--decays", "{truncated_h5}", "--out", "{root}/m.npz"], "not a readable HDF5 file"),
    (["fit", "ssm", "--decays", "{root}/missing.h5", "--out", "{root}/m.npz"], "dataset file not found"),
    (["fit", "ssm", "--decays", "{decays}", "--out", "{root}/m.txt"], "`--out` must end in .npz"),
    (["fit", "ssm", "--decays", "{decays}", "--out", "{root}/m.npz", "--set", "bogus=1"], "`--set bogus`"),
    (["fit", "koopman", "--decays", "{decays}", "--out", "{root}/m.npz", "--set", "delays=-1"], "`delays`"),
    (["fit", "koopman", "--decays", "{empty}", "--out", "{root}/m.npz"], "holds no trajectories"),
    (["fit", "koopman", "--decays", "{bad_csv}", "--out", "{root}/m.npz"], "`time` must be strictly"),
    (["fit", "cc", "--decays", "{two_channels}", "--out", "{root}/m.npz"], "measurement channels must be"),
    (
        ["fit", "ssm", "--decays", "{decays}", "--forced", "{two_channels}", "--out", "{root}/m.npz"],
        "channels must be",
    ),
    (["fit", "koopman", "--decays", "{flat}", "--out", "{root}/m.npz"], "cannot detect the tracker frame"),
    (["predict", "--model", "{not_a_model_npz}", "--data", "{forced}"], "not a readable model file"),
    (["predict", "--model", "{truncated_npz}", "--data", "{forced}"], "not a readable model file"),
    (["predict", "--model", "{model}", "--data", "{two_channels}"], "channels must match the model"),
    (["predict", "--model", "{model}", "--data", "{forced}", "--horizon", "-1"], "`--horizon` must be"),
    (["predict", "--model", "{model}", "--data", "{forced}", "--plot", "{root}/x.xyz"], "not supported"),
    (["compare", "prediction", "--models", "{truncated_npz}", "--data", "{forced}"], "not a readable model"),
    (
        ["compare", "prediction", "--models", "{model}", "--data", "{forced}", "--kind", "decay"],
        "no trajectories",
    ),
    (["testbed", "characterize", "--design", "{bad_toml}"], "`geometry.notch_count` must be an integer"),
    (["testbed", "characterize", "--design", "{garbage_toml}"], "not valid TOML"),
    (["testbed", "characterize", "--design", "{unknown_toml}"], "unknown key `geometry.notch_cuont`"),
    (["testbed", "characterize", "--design", "{root}"], "unknown design"),
    (["testbed", "characterize", "--real", "{flat}"], "cannot detect the tracker frame rate"),
    (["collect", "--design", "{bad_toml}", "--out", "{root}/collected"], "`geometry.notch_count`"),
    (["bench", "mpc", "--model", "{truncated_npz}"], "not a readable model file"),
    (["bench", "mpc", "--steps", "1"], "`steps` must be an integer >= 2"),
    (["track", "--model", "{model}", "--reference", "circle_2s", "--duration", "nan"], "`--duration`"),
    (["track", "--model", "{model}", "--reference", "circle_2s", "--set", "nope=1"], "nope"),
    (["track", "--model", "{model}", "--reference", "circle_2s"], "must match the testbed tracker's"),
]


@pytest.mark.parametrize(
    ("argv", "match"), CASES, ids=[" ".join(c[0][:2]) + f"-{i}" for i, c in enumerate(CASES)]
)
def test_bad_input_gives_one_error_line(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    code, err = _run_in_process(capsys, [a.format(**files) for a in argv])
    _one_line(code, err, match)


SUBPROCESS_CASES = [
    (["fit", "ssm", "--decays", "{truncated_h5}", "--out", "{root}/m.npz"], "not a readable HDF5 file"),
    (["predict", "--model", "{not_a_model_npz}", "--data", "{forced}"], "not a readable model file"),
    (["testbed", "characterize", "--real", "{flat}"], "cannot detect the tracker frame rate"),
]


def test_the_installed_command_prints_one_line_and_no_traceback(files: dict[str, Path]) -> None:
    """The real ``ssmpc`` entry point, in subprocesses (started together to keep this fast)."""
    env = {k: v for k, v in os.environ.items() if k != "SSMPC_DEBUG"}
    processes = [
        (
            subprocess.Popen(
                [str(Path(sys.executable).with_name("ssmpc")), *[a.format(**files) for a in argv]],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            ),
            match,
        )
        for argv, match in SUBPROCESS_CASES
    ]
    for process, match in processes:
        out, err = process.communicate(timeout=120)
        _one_line(process.returncode, err, match)
        assert out == ""


def test_one_line_argument_parser_for_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    """Usage errors (argparse's own) in one line too, once ``main.build_parser`` uses this class."""
    parser = OneLineArgumentParser(prog="ssmpc")
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit")
    fit.add_argument("--steps", type=int, required=True)
    assert isinstance(fit, OneLineArgumentParser)  # sub-commands inherit it
    for argv, match in (
        (["fit", "--steps", "x"], "ssmpc: error: fit: argument --steps: invalid int value: 'x'"),
        (["fit"], "ssmpc: error: fit: the following arguments are required: --steps"),
        (["nope"], "ssmpc: error: argument command: invalid choice: 'nope'"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args(argv)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith(match), err
    assert issubclass(OneLineArgumentParser, argparse.ArgumentParser)
