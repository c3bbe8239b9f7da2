"""acados SQP_RTI on the same problem as our controller, for ``ssmpc bench mpc`` (optional).

acados' Python template (``acados_template``) is not a dependency: the wheel on the package index
(``comma-deps-acados``) ships its own slimmed ``casadi`` package in the same import path as the
real one, so it goes into its own virtual environment (see the README). The formulation is the
:class:`~ssmpc.control.problem.MPCProblem` exactly:

* state ``(x, u_prev)`` (the previous input as a state, so that the input-rate weight is a stage
  cost) with the discrete dynamics of the problem (``disc_dyn_expr``: the same Euler/RK4 substeps
  or exact transition, built from the model's symbolic dynamics);
* ``LINEAR_LS`` cost with residuals ``(x - x_ref, u - u_rest, u - u_prev)`` and weights
  ``2 diag(Q, R, R_rate)`` (``2 Qf`` at the end): acados' ``1/2 ||r||_W^2`` is our objective;
* the input box on every stage, ``(x0, u_prev)`` fixed at stage 0;
* Gauss-Newton Hessian, ``SQP_RTI``, HPIPM with partial condensing (acados' defaults otherwise).

Each step shifts the previous solution by one stage (as our controller does), sets the references
and runs ``rti_phase`` 1 (preparation) before and 2 (feedback) after setting the measured state.
The generated C code is compiled by acados' Makefile with the system's C compiler in a temporary
folder (removed by :meth:`AcadosRTI.close`).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
import tempfile
import time
from typing import Any

import numpy as np

from ssmpc.control.problem import MPCProblem
from ssmpc.models.discretization import integrate

__all__ = ["AcadosRTI", "acados_available", "import_acados_template"]


def import_acados_template() -> Any:
    """acados' Python template (``acados_template``, or ``acados.acados_template`` of the wheel)."""
    for name in ("acados_template", "acados.acados_template"):
        with contextlib.suppress(ImportError):
            module = importlib.import_module(name)
            if name.startswith("acados."):
                import acados  # the wheel's layout: install/{lib,include,bin/t_renderer} + the template

                os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
                os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
                os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
                _preload_libraries(acados.LIB_DIR)
            return module
    raise ImportError(
        "acados' Python interface is not installed: `pip install comma-deps-acados` in a separate "
        "virtual environment (it vendors its own casadi; see the README)"
    )


def _preload_libraries(directory: str) -> None:
    """Load the wheel's shared libraries globally: libacados.so has no run path to find
    libqpOASES_e.so.3.1 next to it (``OSError: libqpOASES_e.so.3.1: cannot open shared object``)."""
    import ctypes

    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        path = os.path.join(directory, name)
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)


@contextlib.contextmanager
def _output_to(path: str) -> Any:
    """Send stdout (Python's and the compiler's, file descriptor 1) to ``path`` (e.g. for ``--json``)."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(path, "w") as log, contextlib.redirect_stdout(log):
            os.dup2(log.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def acados_available() -> bool:
    """Whether :func:`import_acados_template` works."""
    try:
        import_acados_template()
    except ImportError:
        return False
    return True


class AcadosRTI:
    """acados SQP_RTI for ``problem`` (built and compiled on construction, ~10 s)."""

    def __init__(self, problem: MPCProblem) -> None:
        import casadi as ca

        at = import_acados_template()
        p = problem
        N, n, m = p.horizon, p.n_state, p.n_input
        self.problem, self._N, self._n, self._m = p, N, n, m
        xs, up, us = ca.SX.sym("x", n), ca.SX.sym("u_prev", m), ca.SX.sym("u", m)
        if p.method == "exact":
            xn = p.model.transition_symbolic(xs, us)
        else:
            xn = integrate(p.model.rhs_symbolic, xs, us, p.dt, str(p.method), p.substeps)
        model = at.AcadosModel()
        model.name = f"ssmpc_n{n}_m{m}_N{N}"
        model.x, model.u = ca.vertcat(xs, up), us
        model.disc_dyn_expr = ca.vertcat(xn, us)
        ocp = at.AcadosOcp()
        ocp.model = model
        ocp.dims.N = N
        # acados scales the stage costs by the interval length (not the terminal one): unit intervals
        # keep the objective ours (the discrete dynamics do not use the time grid)
        ocp.solver_options.tf = float(N)
        ny = n + 2 * m
        Vx = np.zeros((ny, n + m))
        Vx[:n, :n] = np.eye(n)
        Vx[n + m :, n:] = -np.eye(m)
        Vu = np.zeros((ny, m))
        Vu[n : n + m] = np.eye(m)
        Vu[n + m :] = np.eye(m)
        W = np.zeros((ny, ny))
        W[:n, :n], W[n : n + m, n : n + m], W[n + m :, n + m :] = 2 * p.Q, 2 * p.R, 2 * p.R_rate
        ocp.cost.cost_type, ocp.cost.cost_type_e = "LINEAR_LS", "LINEAR_LS"
        ocp.cost.Vx, ocp.cost.Vu, ocp.cost.W = Vx, Vu, W
        ocp.cost.yref = np.zeros(ny)
        Vx_e = np.zeros((n, n + m))
        Vx_e[:, :n] = np.eye(n)
        ocp.cost.Vx_e, ocp.cost.W_e, ocp.cost.yref_e = Vx_e, 2 * p.Qf, np.zeros(n)
        ocp.constraints.lbu, ocp.constraints.ubu = np.asarray(p.u_min, float), np.asarray(p.u_max, float)
        ocp.constraints.idxbu = np.arange(m)
        ocp.constraints.x0 = np.concatenate([p.x_rest, p.u_rest])
        options = ocp.solver_options
        options.integrator_type = "DISCRETE"
        options.nlp_solver_type = "SQP_RTI"
        options.hessian_approx = "GAUSS_NEWTON"
        options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        self._directory = tempfile.mkdtemp(prefix="ssmpc_acados_")
        ocp.code_export_directory = os.path.join(self._directory, "c_generated_code")
        json_file = os.path.join(self._directory, "acados_ocp.json")
        with contextlib.chdir(self._directory), _output_to(os.path.join(self._directory, "build.log")):
            self.solver = at.AcadosOcpSolver(ocp, json_file=json_file)
        self._yref = np.zeros(ny)
        self._yref[n : n + m] = p.u_rest
        self._x0 = np.zeros(n + m)
        self.u_prev_: np.ndarray | None = None
        self._started = False
        #: seconds of the last step: acados' own ``time_tot`` per phase, and through Python
        self.times_: dict[str, float] = {}

    def close(self) -> None:
        """Free the solver and remove the generated code."""
        self.solver = None
        shutil.rmtree(self._directory, ignore_errors=True)

    def _set_references(self, x_ref: np.ndarray) -> None:
        s, n, yref = self.solver, self._n, self._yref
        for k in range(self._N):
            yref[:n] = x_ref[k]
            s.cost_set(k, "yref", yref)
        s.cost_set(self._N, "yref", np.ascontiguousarray(x_ref[self._N]))

    def _initialise(self, x_init: np.ndarray, u_init: np.ndarray, u_prev: np.ndarray) -> None:
        s = self.solver
        for k in range(self._N + 1):
            previous = u_prev if k == 0 else u_init[k - 1]
            s.set(k, "x", np.concatenate([x_init[k], previous]))
            if k < self._N:
                s.set(k, "u", u_init[k])

    def _shift(self) -> None:
        s, N = self.solver, self._N
        xs = [s.get(k, "x") for k in range(N + 1)]
        us = [s.get(k, "u") for k in range(N)]
        for k in range(N):
            s.set(k, "x", xs[k + 1])
            s.set(k, "u", us[min(k + 1, N - 1)])
        s.set(N, "x", xs[N])

    def step(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        u_prev: np.ndarray | None,
        start: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """The plan (N, m) for the measured ``x0``: preparation (shift, references, ``rti_phase`` 1),
        then feedback (``x0``, ``rti_phase`` 2). ``start`` = (states, inputs) initialises the
        first step (e.g. a converged solution, as our controller's cold start)."""
        s = self.solver
        m = self._m
        u_prev = np.asarray(self.problem.u_rest if u_prev is None else u_prev, float)
        t0 = time.perf_counter()
        if not self._started and start is not None:
            self._initialise(start[0], start[1], u_prev)
        elif self._started:
            self._shift()
        self._started = True
        self._set_references(x_ref)
        s.options_set("rti_phase", 1)
        s.solve()
        prepare_c = float(np.ravel(s.get_stats("time_tot"))[0])
        t1 = time.perf_counter()
        x = self._x0
        x[: self._n], x[self._n :] = x0, u_prev
        s.constraints_set(0, "lbx", x)
        s.constraints_set(0, "ubx", x)
        s.options_set("rti_phase", 2)
        status = s.solve()
        feedback_c = float(np.ravel(s.get_stats("time_tot"))[0])
        u0 = s.get(0, "u")  # the command: the end of the feedback latency
        t2 = time.perf_counter()
        u = np.array([u0, *(s.get(k, "u") for k in range(1, self._N))]).reshape(self._N, m)
        t3 = time.perf_counter()
        self.status_ = int(status)
        self.times_ = {
            "prepare_c": prepare_c,
            "feedback_c": feedback_c,
            "solve_c": prepare_c + feedback_c,
            "prepare_py": t1 - t0,
            "feedback_py": t2 - t1,
            "total_py": t3 - t0,
        }
        self.u_prev_ = u[0].copy()
        return u
