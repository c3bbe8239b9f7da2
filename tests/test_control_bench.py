"""``ssmpc bench mpc`` and benchmarks/bench_mpc.py: rows, keys, and the solvers agreeing on cost."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ssmpc.cli.main import main
from ssmpc.control.benchmark import BENCH_SOLVERS, available_solvers, run_mpc_benchmark
from ssmpc.control.linearization import c_compiler
from ssmpc.control.testing import LinearTestModel

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"solver", "horizon", "median_ms", "p99_ms", "cost"}
#: the solvers that run here (acados-rti only where acados' Python interface is installed)
HERE = [name for name, why in available_solvers().items() if not why]
PHASE_KEYS = {f"{phase}_{stat}_ms" for phase in ("prepare", "feedback") for stat in ("median", "p99")}


def test_bench_mpc_json_rows(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--json", "--model", "synthetic", "--horizons", "4", "6", "--steps", "6", "--warmup", "2"]
    code = main(["bench", "mpc", *args])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["solver"], r["horizon"]) for r in rows] == [(s, n) for n in (4, 6) for s in HERE]
    assert set(HERE) <= set(BENCH_SOLVERS) and "ssmpc-rti-joint" in HERE
    for row in rows:
        if row["solver"] in ("ssmpc-rti", "acados-rti"):
            # the preparation and feedback phases of the split RTI step, and where the time goes
            assert PHASE_KEYS <= set(row)
            assert row["feedback_median_ms"] <= row["median_ms"] * (1 + 1e-9)
        if row["solver"] == "ssmpc-rti":
            assert {"feedback/qp", "feedback/stage0", "prepare/condense", "prepare/linearise"} <= set(
                row["phases_ms"]
            )
        assert KEYS <= set(row) and (row["model"], row["n_state"], row["n_input"]) == ("synthetic", 3, 4)
        assert 0 < row["median_ms"] <= row["p99_ms"]
        # the synthetic model has symbolic dynamics: the default derivatives are CasADi's
        ours = "casadi-jit" if c_compiler() else "casadi"
        assert row["derivatives"] == (ours if row["solver"].startswith("ssmpc-") else "casadi")
    by = {(r["solver"], r["horizon"]): r["cost"] for r in rows}
    for n in (4, 6):
        # all four solve the same problem on the same states: the plans' costs agree closely
        assert by[("ssmpc-converged", n)] == pytest.approx(by[("ipopt", n)], rel=1e-6)
        assert by[("ssmpc-rti", n)] == pytest.approx(by[("ssmpc-converged", n)], rel=1e-3)
        assert by[("casadi-qrqp-rti", n)] == pytest.approx(by[("ssmpc-converged", n)], rel=1e-3)
        # the split and the joint RTI step are the same iteration
        assert by[("ssmpc-rti", n)] == pytest.approx(by[("ssmpc-rti-joint", n)], rel=1e-9)


def test_default_bench_model_is_an_ssm_of_the_testbed(capsys: pytest.CaptureFixture[str]) -> None:
    # no --model: an SSM fitted in memory on a quick collection of the default design
    code = main(["bench", "mpc", "--json", "--horizons", "5", "--steps", "4", "--warmup", "1"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["solver"] for r in rows] == HERE
    assert {r["model"] for r in rows} == {"ssm:diamond_70A"}
    assert rows[0]["n_state"] >= 4 and rows[0]["n_input"] == 4
    assert rows[0]["derivatives"] == ("casadi-jit" if c_compiler() else "casadi")
    by = {r["solver"]: r["cost"] for r in rows}
    assert by["ssmpc-converged"] == pytest.approx(by["ipopt"], rel=1e-6)
    assert by["ssmpc-rti"] == pytest.approx(by["ssmpc-converged"], rel=1e-3)


def test_bench_model_names() -> None:
    from ssmpc.control.benchmark import bench_model

    synthetic = bench_model("synthetic")
    assert (synthetic.label, synthetic.problem_options, synthetic.model.n_state_) == ("synthetic", {}, 3)
    with pytest.raises(ValueError, match="`model` must be 'ssm', 'real', 'synthetic' or an existing model"):
        bench_model("/nonexistent/model.npz")


def test_bench_mpc_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "mpc", "--horizons", "0", "--steps", "3"]) == 2
    assert "every horizon must be an integer >= 1; received 0" in capsys.readouterr().err
    assert main(["bench", "mpc", "--solvers", "acados", "--steps", "3"]) == 2
    assert "unknown solver(s) ['acados']" in capsys.readouterr().err
    if "acados-rti" not in HERE:
        assert main(["bench", "mpc", "--solvers", "acados-rti", "--steps", "3"]) == 2
        assert "solver(s) not available here: {'acados-rti'" in capsys.readouterr().err


def test_bench_with_a_discrete_model() -> None:
    # a Koopman-shaped (discrete-time linear) model plugs in unchanged
    model = LinearTestModel().fit()
    rows = run_mpc_benchmark(model, horizons=(5,), steps=4, warmup=1, solvers=("ssmpc-rti", "ipopt"))
    assert rows[0]["cost"] == pytest.approx(rows[1]["cost"], rel=1e-6)
    with pytest.raises(ValueError, match="unknown solver"):
        run_mpc_benchmark(model, solvers=("nope",))


def test_wrapper_script_prints_the_same_rows() -> None:
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "bench_mpc.py"),
            "--json",
            "--model",
            "synthetic",
            "--horizons",
            "3",
            "--steps",
            "3",
            "--warmup",
            "1",
            "--solvers",
            "ssmpc-rti",
            "ssmpc-converged",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    rows = json.loads(out.stdout)
    assert [r["solver"] for r in rows] == ["ssmpc-rti", "ssmpc-converged"] and KEYS <= set(rows[0])


def test_problem_options_reach_the_problem() -> None:
    from ssmpc.control.benchmark import default_problem

    model = LinearTestModel().fit()
    p = default_problem(model, 4, u_min=-2.0, u_max=2.0, u_rest=0.0, R=0.5)
    assert (p.u_min[0], p.u_max[0], p.u_rest[0], p.R[0, 0], p.horizon, p.dt) == (
        -2.0,
        2.0,
        0.0,
        0.5,
        4,
        0.025,
    )
    rows = run_mpc_benchmark(
        model,
        horizons=(4,),
        steps=3,
        warmup=0,
        solvers=("ssmpc-rti",),
        problem_options={"u_min": -2.0, "u_max": 2.0, "u_rest": 0.0},
    )
    assert rows[0]["cost"] > 0
    with pytest.raises(ValueError, match="`u_rest` must lie within"):
        run_mpc_benchmark(model, horizons=(4,), steps=3, problem_options={"u_rest": 9.0})


@pytest.mark.slow
def test_real_data_model_bench_rows() -> None:
    # the SSM fitted on the bundled real measurements (14 states, motor inputs within +-1100)
    rows = run_mpc_benchmark(
        "real", horizons=(4,), steps=4, warmup=1, solvers=("ssmpc-rti", "ssmpc-rti-joint", "ssmpc-converged")
    )
    assert {(r["model"], r["n_state"], r["n_input"]) for r in rows} == {("ssm:real", 14, 2)}
    by = {r["solver"]: r for r in rows}
    assert by["ssmpc-rti"]["cost"] == pytest.approx(by["ssmpc-rti-joint"]["cost"], rel=1e-9)
    assert by["ssmpc-rti"]["cost"] == pytest.approx(by["ssmpc-converged"]["cost"], rel=1e-3)
    assert PHASE_KEYS <= set(by["ssmpc-rti"])
