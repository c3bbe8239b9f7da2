"""Time the MPC step side by side with CasADi (``ssmpc bench mpc``).

The sequence is closed-loop-like: the model itself is the plant, the reference moves (the
model's own response to smooth periodic cable tensions, so it is reachable), and every solver
keeps its own warm start between steps. The state sequence comes from one closed loop run by
the converged controller; all solvers see the same states and references, taking turns in
blocks of 20 steps so that load on the machine affects them alike. Everything runs on one
core: BLAS threads are limited to one and the process is pinned to a single CPU while timing.

Model: by default an SSM fitted in memory on a quick, seeded testbed collection of the default
design (:func:`bench_model`, ~10 s, nothing cached), with the design's tension bounds; ``"real"``
the default SSM fitted on the bundled real measurements (behind the shared input path: 14 states,
motor inputs within +-1100);
``"synthetic"`` is the 3-state polynomial test model
(:class:`~ssmpc.control.testing.PolynomialTestModel`) and a path loads a fitted model file.

Solvers: ``ssmpc-rti`` (one Gauss-Newton iteration per step, split into
:meth:`~ssmpc.control.MPCController.prepare` after the command and
:meth:`~ssmpc.control.MPCController.feedback` at the measurement), ``ssmpc-rti-joint`` (the same
iteration in one piece after the measurement, ``split=False``), ``ssmpc-converged`` (to
``tol=1e-8``), ``casadi-qrqp-rti`` (``sqpmethod`` + ``qrqp``, ``max_iter=1``, exact Hessian,
warm-started primal and dual), ``ipopt`` (tolerance 1e-8, primal warm start) and, when acados'
Python interface is importable, ``acados-rti`` (SQP_RTI, HPIPM, see
:mod:`ssmpc.control.acados_rti`). Our time is the whole controller step (validation, warm-start
shift, preparation and feedback), with ``prepare_*``/``feedback_*`` per phase and ``phases_ms``
(medians per piece); CasADi's is its solver call alone; acados' ``median_ms`` is its step through
the Python interface (shift, references, both phases), ``solve_*`` its own C timing
(``time_tot`` of both ``rti_phase`` calls), ``prepare_*``/``feedback_*`` through Python and
``prepare_c_*``/``feedback_c_*`` in C. ``cost`` is the mean, over the timed steps, of the
objective of each solver's returned plan with the states simulated from the measured state (no
gaps), so the columns are comparable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.control.controller import MPCController
from ssmpc.control.problem import MPCProblem
from ssmpc.models.base import SurrogateModel

__all__ = [
    "BENCH_SOLVERS",
    "BENCH_DESIGN",
    "available_solvers",
    "BenchModel",
    "bench_model",
    "check_options",
    "run_mpc_benchmark",
    "default_problem",
    "reachable_reference",
    "single_core",
]

BENCH_SOLVERS = ("ssmpc-rti", "ssmpc-rti-joint", "ssmpc-converged", "casadi-qrqp-rti", "ipopt", "acados-rti")
#: the testbed design whose quick collection the default benchmark model is fitted on
BENCH_DESIGN = "diamond_70A"


@dataclasses.dataclass(frozen=True)
class BenchModel:
    """A model to benchmark, its label and the problem fields it needs (e.g. tension bounds)."""

    model: SurrogateModel
    label: str
    problem_options: dict[str, Any] = dataclasses.field(default_factory=dict)


def bench_model(
    name: str | os.PathLike[str] = "ssm", design: str = BENCH_DESIGN, seed: int = 0
) -> BenchModel:
    """The benchmark's model: ``"ssm"`` (default), ``"real"``, ``"synthetic"`` or a fitted model file.

    ``"ssm"`` collects a quick testbed data set of ``design`` (seeded) in memory, fits an SSM on it
    the way ``ssmpc fit ssm`` does (behind the full shared input path: dead time, lag, features and
    creep set chosen by held-out prediction) and bounds the tensions by the design's pretension and
    maximum tension (the rest input is the pretension). ``"real"`` fits the same on the bundled real
    measurements with no dead time (the search picks none on these data, at twice the fit time):
    lag 100 ms, |u| features, creep filters of 0.5 and 3 s, 14 states, ~20 s.
    """
    if str(name) == "synthetic":
        from ssmpc.control.testing import PolynomialTestModel

        return BenchModel(PolynomialTestModel().fit(), "synthetic")
    if str(name) == "real":
        from ssmpc.datasets import load_real_data
        from ssmpc.models.delay import fit_model

        model, _ = fit_model("ssm", *load_real_data(), input_delay=0)
        # motor positions within +-1100 counts: tiny input weights (as the real-robot test's problem)
        options = {"u_min": -1100.0, "u_max": 1100.0, "u_rest": 0.0, "R": 1e-9, "R_rate": 1e-8}
        return BenchModel(model, "ssm:real", options)
    if str(name) == "ssm":
        from ssmpc.models.delay import fit_model
        from ssmpc.testbed.design import resolve_design
        from ssmpc.testbed.protocols import ProtocolConfig, collect_decays, collect_forced

        resolved = resolve_design(design)
        config = ProtocolConfig.quick()
        decays = collect_decays(resolved, seed, config, progress=False)
        forced = collect_forced(resolved, seed, config, progress=False)
        model, _ = fit_model("ssm", decays, forced)
        low, high = float(resolved.actuation.pretension_n), float(resolved.actuation.max_tension_n)
        return BenchModel(model, f"ssm:{resolved.name}", {"u_min": low, "u_max": high, "u_rest": low})
    from ssmpc.models import load_model

    path = Path(name)
    if not path.exists():
        raise ValueError(
            f"`model` must be 'ssm', 'real', 'synthetic' or an existing model file; received {str(name)!r}"
        )
    return BenchModel(load_model(path), str(path))


@contextlib.contextmanager
def single_core() -> Iterator[None]:
    """Limit BLAS/OpenMP threads to one and pin the process to one CPU (restored afterwards)."""
    from ssmpc.threads import limit_blas_threads

    stack = contextlib.ExitStack()
    stack.enter_context(limit_blas_threads(1))
    affinity = None
    if hasattr(os, "sched_getaffinity"):
        affinity = os.sched_getaffinity(0)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {min(affinity)})
    try:
        with stack:
            yield
    finally:
        if affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, affinity)


def default_problem(model: SurrogateModel, horizon: int, **overrides: Any) -> MPCProblem:
    """The benchmark's problem: unit state weights, 5x at the end, R = R_rate = 1e-3, [0.5, 8] N.

    ``overrides`` replace any :class:`MPCProblem` field (e.g. ``u_min``, ``u_max``, ``u_rest``,
    ``R`` for a model whose inputs are not cable tensions in N).
    """
    n = int(model.n_state_)
    fields: dict[str, Any] = {
        "dt": float(model.dt_) if model.time_domain == "discrete" else 0.025,
        "Q": np.eye(n),
        "Qf": 5.0 * np.eye(n),
        "R": 1e-3,
        "R_rate": 1e-3,
        "u_min": 0.5,
        "u_max": 8.0,
    }
    fields.update(overrides)
    return MPCProblem(model, horizon=horizon, **fields)


def reachable_reference(problem: MPCProblem, samples: int, period_s: float = 4.0) -> np.ndarray:
    """States (samples, n) of the model driven by smooth periodic tensions within the bounds."""
    t = np.arange(samples) * problem.dt
    m = problem.n_input
    phases = 2 * np.pi * np.arange(m) / m
    mid, amp = 0.5 * (problem.u_min + problem.u_max), 0.3 * (problem.u_max - problem.u_min)
    envelope = 1 + 0.3 * np.sin(4 * np.pi * t[:, None] / period_s)
    u = mid + amp * np.sin(2 * np.pi * t[:, None] / period_s + phases) * envelope
    u = np.clip(u, problem.u_min, problem.u_max)
    x = np.empty((samples, problem.n_state))
    x[0] = problem.x_rest
    for k in range(samples - 1):
        x[k + 1] = problem.discrete.step(x[k], u[k])
    return x


def _percentile_ms(times: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(times) * 1e3, q))


def available_solvers() -> dict[str, str]:
    """Every solver of :data:`BENCH_SOLVERS` with ``""`` when it can run here, else the reason."""
    import casadi as ca

    reasons = dict.fromkeys(BENCH_SOLVERS, "")
    version = getattr(ca, "__version__", "unknown version")
    if not ca.has_conic("qrqp"):
        reasons["casadi-qrqp-rti"] = f"this casadi ({version}, {ca.__file__}) has no qrqp plugin"
    if not ca.has_nlpsol("ipopt"):
        reasons["ipopt"] = f"this casadi ({version}, {ca.__file__}) has no ipopt plugin"
    from ssmpc.control.acados_rti import acados_available

    if not acados_available():
        reasons["acados-rti"] = "acados' Python interface is not importable (see the README)"
    return reasons


def check_options(
    horizons: Sequence[int], steps: int, warmup: int, solvers: Sequence[str], block: int = 20
) -> None:
    """Validate the options of :func:`run_mpc_benchmark` (before any expensive work)."""
    if not (isinstance(block, int) and block >= 1):
        raise ValueError(f"`block` must be an integer >= 1; received {block!r}")
    unknown = set(solvers) - set(BENCH_SOLVERS)
    if unknown:
        raise ValueError(f"unknown solver(s) {sorted(unknown)}; expected some of {list(BENCH_SOLVERS)}")
    missing = {name: why for name, why in available_solvers().items() if why and name in solvers}
    if missing:
        raise ValueError(f"solver(s) not available here: {missing}")
    if not (isinstance(steps, int) and steps >= 2):
        raise ValueError(f"`steps` must be an integer >= 2; received {steps!r}")
    if not (isinstance(warmup, int) and 0 <= warmup):
        raise ValueError(f"`warmup` must be an integer >= 0; received {warmup!r}")
    for horizon in horizons:
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"every horizon must be an integer >= 1; received {horizon!r}")


def run_mpc_benchmark(
    model: SurrogateModel | BenchModel | str | None = None,
    horizons: Sequence[int] = (10, 20, 50),
    steps: int = 200,
    warmup: int = 10,
    solvers: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    block: int = 20,
    problem_options: dict[str, Any] | None = None,
    derivatives: str = "auto",
) -> list[dict[str, Any]]:
    """Rows ``{"solver", "horizon", "median_ms", "p99_ms", "cost"}`` for every solver and horizon
    (``solvers=None``: every one that can run here, see :func:`available_solvers`).

    ``model``: a fitted model, a :class:`BenchModel`, or a name for :func:`bench_model` (``None``
    means ``"ssm"``, the SSM fitted on a quick testbed collection). Each row also says ``model``
    (its label), ``n_state``, ``n_input`` and, for our solvers, ``derivatives`` (the evaluation
    of the model's derivatives actually used, see :class:`~ssmpc.control.sqp.SQPSolver`).

    Solvers take turns every ``block`` steps (``block=1`` interleaves them step by step, which
    also measures each with caches cooled by the others). ``problem_options`` override fields
    of :func:`default_problem` (the control period is 0.025 s, the tracker's 40 Hz, unless given);
    ``derivatives`` is passed to our solvers (``"auto"``, ``"numpy"`` or ``"casadi"``).
    """
    if solvers is None:
        solvers = [name for name, why in available_solvers().items() if not why]
    check_options(horizons, steps, warmup, solvers, block)
    if model is None or isinstance(model, str | os.PathLike):
        model = bench_model("ssm" if model is None else model)
    if isinstance(model, BenchModel):
        label, base_options, model = model.label, dict(model.problem_options), model.model
    else:
        label, base_options = type(model).__name__, {}
    options = {**base_options, **(problem_options or {})}
    rows: list[dict[str, Any]] = []
    with single_core():
        for horizon in horizons:
            rows.extend(
                _bench_horizon(
                    model,
                    int(horizon),
                    steps,
                    warmup,
                    list(solvers),
                    progress,
                    block,
                    options,
                    derivatives,
                )
            )
    for row in rows:
        row["model"] = label
        row["n_state"] = int(model.n_state_)
        row["n_input"] = int(model.n_input_)
    return rows


def _bench_horizon(
    model: SurrogateModel,
    horizon: int,
    steps: int,
    warmup: int,
    solvers: list[str],
    progress: Callable[[str], None] | None,
    block: int,
    problem_options: dict[str, Any],
    derivatives: str = "auto",
) -> list[dict[str, Any]]:
    problem = default_problem(model, horizon, **problem_options)
    total = warmup + steps
    ref = reachable_reference(problem, total + horizon + 1)
    # the state sequence: one closed loop with the converged controller, the model as the plant
    driver = MPCController(problem, "converged", tol=1e-8)
    states = np.empty((total, problem.n_state))
    x = problem.x_rest.copy()
    for k in range(total):
        states[k] = x
        x = problem.discrete.step(x, driver.step(x, ref[k : k + horizon + 1]).u)

    # each call returns (plan, input applied before, {timing: seconds}) with "total" always: our
    # whole controller step (validation, shift, preparation and feedback) against CasADi's solver
    # call alone (its Python-side argument packing and warm-start shifting are not counted)
    calls: dict[str, Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None, dict]]] = {}
    used: dict[str, str] = {}  # how each solver evaluates the model's derivatives
    closers: list[Callable[[], None]] = []
    for name in solvers:
        used[name] = "casadi"
        if name.startswith("ssmpc-"):
            mode = "converged" if name == "ssmpc-converged" else "rti"
            controller = MPCController(
                problem, mode, tol=1e-8, derivatives=derivatives, split=name == "ssmpc-rti"
            )
            used[name] = controller.solver.derivatives_
            calls[name] = _ssmpc_call(controller)
        elif name == "acados-rti":
            calls[name], close = _acados_call(problem)
            closers.append(close)
        else:
            calls[name] = _casadi_call(problem, name)
    times: dict[str, list[dict[str, float]]] = {name: [] for name in solvers}
    costs: dict[str, list[float]] = {name: [] for name in solvers}
    # solvers take turns in blocks of `block` steps: load on the machine hits them alike, and
    # within a block each runs with warm caches as in a loop that only controls
    plans: dict[str, list[tuple[np.ndarray, np.ndarray | None]]] = {name: [] for name in solvers}
    try:
        for first in range(0, total, block):
            for name in solvers:
                for k in range(first, min(first + block, total)):
                    u_plan, u_prev, timing = calls[name](states[k], ref[k : k + horizon + 1])
                    if k >= warmup:
                        times[name].append(timing)
                        plans[name].append((u_plan, u_prev))
    finally:
        for close in closers:
            close()
    for name in solvers:
        for k, (u_plan, u_prev) in enumerate(plans[name], start=warmup):
            costs[name].append(problem.simulated_cost(states[k], u_plan, ref[k : k + horizon + 1], u_prev))
    rows = []
    for name in solvers:
        row: dict[str, Any] = {
            "solver": name,
            "horizon": horizon,
            "median_ms": _percentile_ms([t["total"] for t in times[name]], 50),
            "p99_ms": _percentile_ms([t["total"] for t in times[name]], 99),
            "cost": float(np.mean(costs[name])),
            "derivatives": used[name],
        }
        keys = [key for key in times[name][0] if key != "total" and "/" not in key] if times[name] else []
        for key in keys:
            row[f"{key}_median_ms"] = _percentile_ms([t[key] for t in times[name]], 50)
            row[f"{key}_p99_ms"] = _percentile_ms([t[key] for t in times[name]], 99)
        pieces = [key for key in times[name][0] if "/" in key] if times[name] else []
        if pieces:
            row["phases_ms"] = {
                key: _percentile_ms([t.get(key, 0.0) for t in times[name]], 50) for key in pieces
            }
        rows.append(row)
        if progress is not None:
            extra = "".join(
                f", {key} {row[key + '_median_ms']:.3f}"
                for key in ("prepare", "feedback", "solve")
                if key in keys
            )
            progress(
                f"N={horizon} {name}: median {row['median_ms']:.3f} ms, p99 {row['p99_ms']:.3f} ms{extra}"
            )
    return rows


def _ssmpc_call(controller: MPCController) -> Callable[..., Any]:
    """Our controller step, timed as feedback (measurement -> plan) then prepare (after the command)."""
    split = controller.split_rti

    def call(x0: np.ndarray, x_ref: np.ndarray) -> Any:
        u_prev = controller.u_prev_
        prepared = split is not None and split.prepared
        start = time.perf_counter()
        plan = controller.feedback(x0, x_ref).u_plan
        middle = time.perf_counter()
        controller.prepare()
        end = time.perf_counter()
        timing = {"total": end - start}
        if split is not None:
            timing |= {"feedback": middle - start, "prepare": end - middle}
            if prepared:  # the feedback phase's pieces (a cold step has none)
                timing |= {f"feedback/{key}": value for key, value in split.feedback_times_.items()}
            if split.prepared:
                timing |= {f"prepare/{key}": value for key, value in split.prepare_times_.items()}
        return plan, u_prev, timing

    return call


def _casadi_call(problem: MPCProblem, name: str) -> Callable[..., Any]:
    from ssmpc.control.casadi_reference import CasadiReference

    ref_solver = CasadiReference(problem, "qrqp-rti" if name == "casadi-qrqp-rti" else "ipopt", tol=1e-8)
    # the same cold start as our controller: one converged solve at the first step
    starter = CasadiReference(problem, "ipopt", tol=1e-10)

    def call(x0: np.ndarray, x_ref: np.ndarray) -> Any:
        u_prev = ref_solver.u_prev_
        if ref_solver._w is None:
            first = starter.solve(x0, x_ref, u_prev=u_prev)
            out = ref_solver.solve(x0, x_ref, u_init=first["u"], x_init=first["x"], u_prev=u_prev)
        else:
            out = ref_solver.solve(x0, x_ref, u_prev=u_prev)
        ref_solver.u_prev_ = out["u"][0].copy()
        return out["u"], u_prev, {"total": out["solve_time_s"]}

    return call


def _acados_call(problem: MPCProblem) -> tuple[Callable[..., Any], Callable[[], None]]:
    from ssmpc.control.acados_rti import AcadosRTI

    solver = AcadosRTI(problem)
    # the same cold start as our controller: its first step starts from a converged solution
    starter = MPCController(problem, "converged", tol=1e-10)

    def call(x0: np.ndarray, x_ref: np.ndarray) -> Any:
        u_prev = solver.u_prev_
        start = None
        if u_prev is None:
            first = starter.step(x0, x_ref)
            start = (first.x_plan, first.u_plan)
        plan = solver.step(x0, x_ref, u_prev, start=start)
        t = solver.times_
        timing = {"total": t["total_py"], "solve": t["solve_c"], "prepare": t["prepare_py"]}
        timing |= {"feedback": t["feedback_py"], "prepare_c": t["prepare_c"], "feedback_c": t["feedback_c"]}
        return plan, u_prev, timing

    return call, solver.close
