"""acados SQP_RTI (optional) solves the same problem as our controller; its files stay out of the repo."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
import pytest

from ssmpc.control import MPCController
from ssmpc.control.acados_rti import acados_available
from ssmpc.control.benchmark import default_problem, reachable_reference
from ssmpc.control.testing import PolynomialTestModel

pytestmark = pytest.mark.skipif(
    not acados_available(),
    reason="acados' Python interface is not installed (comma-deps-acados vendors its own casadi: it goes "
    "into a separate virtual environment, see the README)",
)

ROOT = Path(__file__).resolve().parents[1]


def test_acados_converges_to_our_solution_and_cleans_up(tmp_path: Path) -> None:
    from ssmpc.control.acados_rti import AcadosRTI

    problem = default_problem(PolynomialTestModel().fit(), 5)
    ref = reachable_reference(problem, 30)
    before = sorted(p.name for p in ROOT.iterdir())
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            solver = AcadosRTI(problem)
    finally:
        os.chdir(cwd)
    directory = Path(solver._directory)
    assert directory.is_dir() and not directory.is_relative_to(ROOT) and not any(tmp_path.iterdir())
    ours = MPCController(problem, "converged", tol=1e-10)
    x = problem.x_rest.copy()
    for k in range(6):
        x = problem.discrete.step(x, ours.step(x, ref[k : k + 6]).u)
    u_prev = ours.u_prev_
    plan = ours.step(x, ref[6:12]).u_plan
    first = solver.step(x, ref[6:12], u_prev, start=(np.tile(x, (6, 1)), np.tile(problem.u_rest, (5, 1))))
    s = solver.solver
    s.options_set("rti_phase", 0)
    for _ in range(30):  # RTI iterations at a fixed state converge to the optimum
        s.solve()
    u = np.array([s.get(k, "u") for k in range(5)])
    np.testing.assert_allclose(u, plan, atol=1e-8)
    assert first.shape == (5, 4) and set(solver.times_) >= {"prepare_c", "feedback_c", "total_py"}
    solver.close()
    assert not directory.exists()
    assert sorted(p.name for p in ROOT.iterdir()) == before
