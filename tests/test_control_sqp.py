"""The Gauss-Newton SQP and the controller, verified against CasADi (IPOPT) on synthetic models."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.control import MPCController, MPCProblem, SolveStatus, SQPSolver
from ssmpc.control.linearization import make_linearizer
from ssmpc.control.testing import LinearTestModel, PolynomialTestModel
from ssmpc.models import discretize

DT = 0.025
N = 20


@pytest.fixture(scope="module")
def poly() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


@pytest.fixture(scope="module")
def linear() -> LinearTestModel:
    return LinearTestModel().fit()


def periodic_reference(k: int, horizon: int = N, amplitude: float = 2.0) -> np.ndarray:
    """A moving tumour-like reference in the synthetic model's coordinates, stages k..k+horizon."""
    t = (k + np.arange(horizon + 1)) * DT
    w = 2 * np.pi * 0.25
    return np.stack(
        [amplitude * np.sin(w * t), 0.75 * amplitude * np.sin(w * t + 1.0), 1.0 + 0.5 * np.sin(2 * w * t)],
        axis=1,
    )


def make_problem(model, **kwargs) -> MPCProblem:
    defaults = {"horizon": N, "Q": np.eye(model.n_state_), "Qf": 5.0 * np.eye(model.n_state_), "R": 1e-3}
    return MPCProblem(model, DT, **{**defaults, **kwargs})


# ---------------------------------------------------------------- linearisation
def stagewise_jacobians(d, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference: Euler/RK4 sensitivities stage by stage, dx and du apart (the former
    ``DiscreteModel.jacobians``), to check the one batched propagator against."""
    n = x.shape[-1]
    h = d.dt / d.substeps
    f, jac = d.model.rhs, d.model.rhs_jacobians
    Ax = np.broadcast_to(np.eye(n), x.shape[:-1] + (n, n)).copy()
    Bx = np.zeros(x.shape[:-1] + (n, u.shape[-1]))
    for _ in range(d.substeps):
        if d.method == "euler":
            A1, B1 = jac(x, u)
            x, Ax, Bx = x + h * f(x, u), Ax + h * (A1 @ Ax), Bx + h * (A1 @ Bx + B1)
            continue
        stages, xs, sx, su = [], x, Ax, Bx
        for c in (0.5, 0.5, 1.0, None):
            A, B = jac(xs, u)
            stages.append((f(xs, u), A @ sx, A @ su + B))
            if c is not None:
                xs, sx, su = x + c * h * stages[-1][0], Ax + c * h * stages[-1][1], Bx + c * h * stages[-1][2]
        x, Ax, Bx = (
            start + (h / 6.0) * sum(w * s[i] for w, s in zip((1.0, 2.0, 2.0, 1.0), stages, strict=True))
            for i, start in enumerate((x, Ax, Bx))
        )
    return x, Ax, Bx


@pytest.mark.parametrize(("method", "substeps"), [("rk4", 1), ("rk4", 3), ("euler", 1), ("euler", 4)])
def test_both_entry_points_equal_the_stagewise_propagation(
    poly: PolynomialTestModel, method: str, substeps: int
) -> None:
    """``make_linearizer`` (the MPC's) and ``DiscreteModel.jacobians`` (the EKF's, the stability
    check's) are one propagator; both equal the stage-by-stage sensitivities to 1e-12."""
    d = discretize(poly, DT, method, substeps)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(9, 3)), rng.uniform(0.5, 8, (9, 4))
    expected = stagewise_jacobians(d, x, u)
    for entry in (make_linearizer(d)(x, u), d.jacobians(x, u)):
        for ours, reference in zip(entry, expected, strict=True):
            np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-12)
    # one state against a batch of inputs: jacobians broadcasts x over u's batch
    for ours, reference in zip(d.jacobians(x[0], u), stagewise_jacobians(d, x[0], u), strict=True):
        np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-12)


def test_rk4_jacobians_match_finite_differences(poly: PolynomialTestModel) -> None:
    d = discretize(poly, DT, "rk4")
    x, u = np.array([0.7, -0.4, 1.1]), np.array([1.0, 3.0, 0.5, 2.0])
    _, A, B = make_linearizer(d)(x[None], u[None])
    eps = 1e-6
    for j in range(3):
        e = np.eye(3)[j] * eps
        np.testing.assert_allclose(A[0][:, j], (d.step(x + e, u) - d.step(x - e, u)) / (2 * eps), atol=1e-8)
    for j in range(4):
        e = np.eye(4)[j] * eps
        np.testing.assert_allclose(B[0][:, j], (d.step(x, u + e) - d.step(x, u - e)) / (2 * eps), atol=1e-8)


# ---------------------------------------------------------------- against IPOPT
@pytest.mark.parametrize(
    "extra",
    [{}, {"R_rate": 1e-2}, {"R_rate": 1e-3, "rate_limit": 0.5}, {"method": "euler", "substeps": 3}],
    ids=["box", "rate-weight", "rate-limit", "euler-substeps"],
)
def test_converged_solution_matches_ipopt(poly: PolynomialTestModel, extra: dict) -> None:
    from ssmpc.control.casadi_reference import CasadiReference

    problem = make_problem(poly, **extra)
    x0, x_ref, u_prev = (
        np.array([0.5, -0.3, 0.2]),
        periodic_reference(3, amplitude=3.0),
        np.array([1.0, 2, 1, 1]),
    )
    ours = SQPSolver(problem, "converged", tol=1e-12).solve(x0, x_ref, u_prev=u_prev)
    ipopt = CasadiReference(problem, "ipopt", tol=1e-12).solve(x0, x_ref, u_prev=u_prev)
    assert ours.status is SolveStatus.SOLVED and ipopt["success"]
    scale = np.abs(ipopt["u"]).max()
    assert np.abs(ours.u - ipopt["u"]).max() <= 1e-6 * scale
    assert ours.cost == pytest.approx(ipopt["cost"], rel=1e-9)
    assert np.abs(ours.x - ipopt["x"]).max() <= 1e-6 * np.abs(ipopt["x"]).max()
    # bounds are active in this problem, so the test exercises the constrained QP
    assert np.any(ours.active != 0)


def test_linear_model_one_iteration_is_exact(linear: LinearTestModel) -> None:
    problem = make_problem(linear, Q=np.eye(6), Qf=np.eye(6))
    rng = np.random.default_rng(5)
    x0 = rng.normal(size=6)
    x_ref = np.tile(rng.normal(size=6) * 2, (N + 1, 1))
    rti = SQPSolver(problem, "rti").solve(x0, x_ref)
    conv = SQPSolver(problem, "converged", tol=1e-12).solve(x0, x_ref)
    assert rti.status is SolveStatus.RTI_STEP and conv.status is SolveStatus.SOLVED
    assert np.any(rti.active != 0)
    np.testing.assert_allclose(rti.u, conv.u, atol=1e-9)
    assert rti.cost == pytest.approx(conv.cost, rel=1e-12)
    assert conv.iterations <= 2  # the second iteration only confirms a zero step


def test_linear_model_matches_ipopt(linear: LinearTestModel) -> None:
    from ssmpc.control.casadi_reference import CasadiReference

    problem = make_problem(linear, horizon=10, Q=np.eye(6), Qf=np.eye(6), R_rate=1e-2)
    x0, x_ref = np.full(6, 0.5), np.tile(np.linspace(-2, 2, 6), (11, 1))
    ours = SQPSolver(problem, "rti").solve(x0, x_ref)
    ipopt = CasadiReference(problem, "ipopt").solve(x0, x_ref)
    np.testing.assert_allclose(ours.u, ipopt["u"], atol=1e-6 * np.abs(ipopt["u"]).max())


# ---------------------------------------------------------------- warm start and closed loop
def test_warm_start_reduces_iterations(poly: PolynomialTestModel) -> None:
    problem = make_problem(poly)
    solver = SQPSolver(problem, "converged", tol=1e-10)
    x0, x_ref = np.array([0.3, 0.1, 0.5]), periodic_reference(0)
    first = solver.solve(x0, x_ref)
    x1 = problem.discrete.step(x0, first.u[0])
    x_ref1 = periodic_reference(1)
    cold = solver.solve(x1, x_ref1)
    shifted_u = np.vstack([first.u[1:], first.u[-1:]])
    shifted_x = np.vstack([first.x[1:], first.x[-1:]])
    warm = solver.solve(x1, x_ref1, u_init=shifted_u, x_init=shifted_x, active_init=first.active)
    assert cold.status is SolveStatus.SOLVED and warm.status is SolveStatus.SOLVED
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-8)


def closed_loop(problem: MPCProblem, mode: str, steps: int = 100) -> tuple[float, list, list]:
    controller = MPCController(problem, mode, tol=1e-10)
    x = np.zeros(problem.n_state)
    total, statuses, inputs = 0.0, [], []
    for k in range(steps):
        x_ref = periodic_reference(k)
        step = controller.step(x, x_ref)
        e, du = x - x_ref[0], step.u - problem.u_rest
        total += e @ problem.Q @ e + du @ problem.R @ du
        statuses.append(step.status)
        inputs.append(step.u)
        x = problem.discrete.step(x, step.u)  # the model itself is the plant
    return total, statuses, inputs


def test_rti_closed_loop_cost_is_within_1e4_of_converged(poly: PolynomialTestModel) -> None:
    problem = make_problem(poly)
    rti, rti_status, rti_u = closed_loop(problem, "rti")
    conv, conv_status, _ = closed_loop(problem, "converged")
    assert all(s is SolveStatus.RTI_STEP for s in rti_status[1:])
    assert all(s is SolveStatus.SOLVED for s in conv_status)
    assert abs(rti - conv) / conv <= 1e-4
    u = np.array(rti_u)
    assert np.all(u >= problem.u_min) and np.all(u <= problem.u_max)
    assert np.any(u == problem.u_min)  # the bounds are active along the loop


def test_controller_reset_forgets_the_warm_start(poly: PolynomialTestModel) -> None:
    problem = make_problem(poly, horizon=10)
    c = MPCController(problem, "rti", cold_start="rti")
    x_ref = periodic_reference(0, horizon=10)
    first = c.step(np.zeros(3), x_ref)
    second = c.step(np.zeros(3), x_ref)
    c.reset()
    again = c.step(np.zeros(3), x_ref)
    np.testing.assert_array_equal(first.u, again.u)
    assert not np.array_equal(first.u, second.u)
    assert c.u_prev_ is not None and c.steps_ == 1


# ---------------------------------------------------------------- bounds always hold
@settings(max_examples=40, deadline=None)
@given(
    x0=st.lists(st.floats(-4, 4, allow_nan=False), min_size=3, max_size=3),
    offset=st.lists(st.floats(-6, 6, allow_nan=False), min_size=3, max_size=3),
    k=st.integers(0, 200),
    mode=st.sampled_from(["rti", "converged"]),
    rate=st.sampled_from([None, 0.7]),
)
def test_inputs_always_within_bounds(x0: list, offset: list, k: int, mode: str, rate: float | None) -> None:
    model = PolynomialTestModel().fit()
    problem = make_problem(model, horizon=8, rate_limit=rate, R_rate=1e-3)
    controller = MPCController(problem, mode, max_iterations=15)
    x = np.array(x0)
    previous = None
    for j in range(3):
        x_ref = periodic_reference(k + j, horizon=8, amplitude=3.0) + np.array(offset)
        step = controller.step(x, x_ref)
        assert step.u_plan.shape == (8, 4)
        assert np.all(step.u_plan >= problem.u_min) and np.all(step.u_plan <= problem.u_max)
        if rate is not None and step.status.ok:
            u_all = step.u_plan if previous is None else np.vstack([previous, step.u_plan])
            assert np.all(np.abs(np.diff(u_all, axis=0)) <= rate + 1e-9)
        previous = step.u
        x = problem.discrete.step(x, step.u)


def test_status_and_validation(poly: PolynomialTestModel) -> None:
    problem = make_problem(poly, horizon=5)
    with pytest.raises(ValueError, match="`mode` must be one of"):
        SQPSolver(problem, "fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`tol` must be a positive number"):
        SQPSolver(problem, tol=0)
    solver = SQPSolver(problem, "converged", max_iterations=1)
    with pytest.raises(ValueError, match=r"`x_ref` must have shape \(6, 3\)"):
        solver.solve(np.zeros(3), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"`x0` must have shape \(3,\)"):
        solver.solve(np.zeros(4), np.zeros((6, 3)))
    res = solver.solve(np.zeros(3), periodic_reference(0, horizon=5, amplitude=3.0))
    assert res.status is SolveStatus.MAX_ITERATIONS and not res.status.ok
    assert res.to_dict()["status"] == "max_iterations"


# ---------------------------------------------------------------- model interface paths
def test_fused_fast_path_equals_the_separate_calls(poly: PolynomialTestModel) -> None:
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=(7, 3)) * 2, rng.uniform(0.5, 8, (7, 4))
    f, J, B = poly.rhs_and_jacobians(x, u)
    J2, B2 = poly.rhs_jacobians(x, u)
    np.testing.assert_allclose(f, poly.rhs(x, u), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(J, J2, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(B, B2)


class PlainPolynomial(PolynomialTestModel):
    """The same model seen only through the base interface (no fused fast path)."""

    kind = "plain-polynomial"
    rhs_and_jacobians = None  # type: ignore[assignment]


def test_a_model_with_only_the_base_interface_gives_the_same_plan(poly: PolynomialTestModel) -> None:
    plain = PlainPolynomial().fit()
    x0, x_ref = np.array([0.2, -0.1, 0.4]), periodic_reference(2, horizon=10, amplitude=3.0)
    ours = SQPSolver(make_problem(poly, horizon=10), "converged", tol=1e-12).solve(x0, x_ref)
    other = SQPSolver(make_problem(plain, horizon=10), "converged", tol=1e-12).solve(x0, x_ref)
    np.testing.assert_allclose(ours.u, other.u, atol=1e-10)
    assert ours.iterations == other.iterations


# ---------------------------------------------------------------- slow accuracy runs
@pytest.mark.slow
def test_long_closed_loop_at_n50_rti_tracks_converged(poly: PolynomialTestModel) -> None:
    from ssmpc.control.casadi_reference import CasadiReference

    problem = make_problem(poly, horizon=50, R_rate=1e-3)
    rti = MPCController(problem, "rti")
    conv = SQPSolver(problem, "converged", tol=1e-10)
    ipopt = CasadiReference(problem, "ipopt", tol=1e-12)
    x, worst = np.zeros(3), 0.0
    for k in range(300):
        x_ref = periodic_reference(k, horizon=50)
        u_prev = rti.u_prev_
        step = rti.step(x, x_ref)
        if k % 50 == 10:
            best = conv.solve(x, x_ref, u_prev=u_prev)
            ref = ipopt.solve(x, x_ref, u_prev=u_prev)
            assert np.abs(best.u - ref["u"]).max() <= 1e-6 * np.abs(ref["u"]).max()
            planned = problem.simulated_cost(x, step.u_plan, x_ref, u_prev)
            worst = max(worst, (planned - best.cost) / best.cost)
        x = problem.discrete.step(x, step.u)
    assert worst <= 1e-3


@pytest.mark.slow
def test_fitted_ssm_of_the_real_robot_plugs_in() -> None:

    from ssmpc.control.benchmark import bench_model
    from ssmpc.control.casadi_reference import CasadiReference

    # the default real-data model (`ssmpc bench mpc --model real`): the SSM behind the full shared
    # input path, [v, |v|] features (smoothed |v|) and creep states. Without the single-shooting
    # safeguard of the line search the converged SQP stalled on the SSM's former own add-ons (cost
    # 10.4 against IPOPT's 3.43: the l1 merit cut every step short)
    model = bench_model("real").model
    assert model.n_creep_ > 0 and model.input_features_ == "abs"
    with pytest.warns(UserWarning, match="makes the stable input_path model unstable"):
        MPCProblem(model, DT, horizon=10, u_min=-1100, u_max=1100, u_rest=0.0, method="euler")
    problem = MPCProblem(model, DT, horizon=10, u_min=-1100, u_max=1100, u_rest=0.0, R=1e-9, R_rate=1e-8)
    assert problem.stability().discrete_stable
    x_ref = np.tile(model.encode_sequence(np.zeros((1, len(model.measurement_names_))) + 0.5)[0], (11, 1))
    x0 = np.zeros(model.n_state_)
    ours = SQPSolver(problem, "converged", tol=1e-6).solve(x0, x_ref)
    ref = CasadiReference(problem, "ipopt").solve(x0, x_ref)
    assert ours.status is SolveStatus.SOLVED  # Gauss-Newton on a large residual: linear convergence
    assert ours.cost == pytest.approx(ref["cost"], rel=1e-6)  # measured 1e-14
    assert np.all(np.abs(ours.u) <= 1100)


class NanModel(PolynomialTestModel):
    """Linearisation along the horizon returns NaN (a broken surrogate): the solver must still
    answer within bounds. Unbatched calls (the problem's stability check at rest) stay finite."""

    kind = "nan-polynomial"

    def rhs_and_jacobians(self, x, u):  # type: ignore[override]
        f, J, B = super().rhs_and_jacobians(x, u)
        return (f * np.nan if np.ndim(x) > 1 else f), J, B


class NanAtRest(PolynomialTestModel):
    """A surrogate whose dynamics are NaN everywhere (e.g. a corrupted coefficient)."""

    kind = "nan-everywhere"

    def rhs_and_jacobians(self, x, u):  # type: ignore[override]
        f, J, B = super().rhs_and_jacobians(x, u)
        return f * np.nan, J * np.nan, B

    def rhs_jacobians(self, x, u):  # type: ignore[override]
        J, B = super().rhs_jacobians(x, u)
        return J * np.nan, B


def test_a_model_broken_at_rest_is_refused_when_the_problem_is_built() -> None:
    with pytest.raises(
        ValueError,
        match=r"NanAtRest model.s linearisation at rest .* must be finite; received spectral radius nan",
    ):
        make_problem(NanAtRest().fit(), horizon=5)


@pytest.mark.parametrize("mode", ["rti", "converged"])
def test_a_broken_model_gives_a_failure_status_and_safe_inputs(mode: str) -> None:
    problem = make_problem(NanModel().fit(), horizon=5)
    res = SQPSolver(problem, mode).solve(np.zeros(3), np.ones((6, 3)))
    assert not res.status.ok
    assert res.status in (SolveStatus.NONFINITE, SolveStatus.LINE_SEARCH_FAILED, SolveStatus.QP_FAILED)
    assert np.all(np.isfinite(res.u))
    assert np.all(res.u >= problem.u_min) and np.all(res.u <= problem.u_max)


class Duffing(PolynomialTestModel):
    """x'' + 2 zeta w x' + w^2 x + k3 x^3 = b (u - u_rest): 2 states, 1 input (no fused fast path)."""

    kind = "duffing-test"
    rhs_and_jacobians = None  # type: ignore[assignment]

    def fit(self, decays=(), forced=()):  # type: ignore[override]
        self.w, self.z, self.k3, self.b = 2 * np.pi * 3.3, 0.09, 40.0, 30.0
        self.input_rest_ = np.array([0.5])
        self.measurement_names_, self.input_names_ = ("tip_x", "tip_y", "tip_z"), ("cable",)
        self.n_state_, self.n_input_, self.n_history_, self.dt_ = 2, 1, 1, DT
        return self

    def rhs(self, x, u):  # type: ignore[override]
        p, v = x[..., 0], x[..., 1]
        a = -2 * self.z * self.w * v - self.w**2 * p - self.k3 * p**3 + self.b * (u[..., 0] - 0.5)
        return np.stack([v, a], axis=-1)

    def rhs_jacobians(self, x, u):  # type: ignore[override]
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        A = np.zeros(batch + (2, 2))
        A[..., 0, 1] = 1.0
        A[..., 1, 0] = -(self.w**2) - 3 * self.k3 * x[..., 0] ** 2
        A[..., 1, 1] = -2 * self.z * self.w
        B = np.zeros(batch + (2, 1))
        B[..., 1, 0] = self.b
        return A, B

    def rhs_symbolic(self, x, u):  # type: ignore[override]
        import casadi as ca

        a = -2 * self.z * self.w * x[1] - self.w**2 * x[0] - self.k3 * x[0] ** 3 + self.b * (u[0] - 0.5)
        return ca.vertcat(x[1], a)


@pytest.mark.parametrize("horizon", [1, 2, 7])
def test_single_input_model_and_short_horizons_match_ipopt(horizon: int) -> None:
    from ssmpc.control.casadi_reference import CasadiReference

    model = Duffing().fit()
    problem = MPCProblem(model, DT, horizon, Q=[100.0, 1.0], R=1e-4, u_min=0.5, u_max=3.0)
    x0 = np.array([0.3, -2.0])
    x_ref = np.tile([0.4, 0.0], (horizon + 1, 1))
    ours = SQPSolver(problem, "converged", tol=1e-12).solve(x0, x_ref)
    ref = CasadiReference(problem, "ipopt").solve(x0, x_ref)
    assert ours.status is SolveStatus.SOLVED
    np.testing.assert_allclose(ours.u, ref["u"], atol=1e-6 * np.abs(ref["u"]).max())
    assert ours.cost == pytest.approx(ref["cost"], rel=1e-8)


def test_binding_rate_limit_holds_along_a_closed_loop(poly: PolynomialTestModel) -> None:
    rate = 0.1
    problem = make_problem(poly, R_rate=1e-3, rate_limit=rate)
    controller = MPCController(problem, "rti")
    x, applied, binding = np.zeros(3), [], 0
    for k in range(60):
        step = controller.step(x, periodic_reference(k, amplitude=3.0))
        assert step.status is SolveStatus.RTI_STEP or (k == 0 and step.status is SolveStatus.SOLVED)
        binding += int(np.any(step.result.active_rows != 0))
        applied.append(step.u)
        x = problem.discrete.step(x, step.u)
    steps = np.abs(np.diff(np.array(applied), axis=0))
    assert steps.max() <= rate + 1e-9
    assert binding >= 30  # the limit is active most of the time, so the general QP path is exercised


@pytest.mark.parametrize("which", ["poly", "linear", "duffing"])
def test_casadi_derivatives_equal_the_numpy_ones(which: str) -> None:
    from ssmpc.control.linearization import make_casadi_linearizer

    model = {"poly": PolynomialTestModel, "linear": LinearTestModel, "duffing": Duffing}[which]().fit()
    problem = make_problem(model, horizon=6, Q=np.eye(model.n_state_), Qf=np.eye(model.n_state_))
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=(6, model.n_state_)), rng.uniform(0.5, 3.0, (6, model.n_input_))
    for ours, compiled in zip(
        make_linearizer(problem.discrete)(x, u), make_casadi_linearizer(problem.discrete)(x, u), strict=True
    ):
        np.testing.assert_allclose(compiled, ours, rtol=1e-12, atol=1e-12)
    x0, x_ref = x[0], np.tile(x[1], (7, 1))
    a = SQPSolver(problem, "converged", tol=1e-12).solve(x0, x_ref)
    b = SQPSolver(problem, "converged", tol=1e-12, derivatives="casadi").solve(x0, x_ref)
    np.testing.assert_allclose(a.u, b.u, atol=1e-10)
    with pytest.raises(ValueError, match="`derivatives` must be one of"):
        SQPSolver(problem, derivatives="jax")  # type: ignore[arg-type]


@pytest.mark.parametrize("which", ["poly", "duffing"])
def test_one_stage_block_equals_the_batched_stage(which: str) -> None:
    """The split RTI's feedback evaluates one stage as a block [F | A | B]: the CasADi path (its own
    buffer, overwritten by the next call) and the generic one give the batched lineariser's numbers."""
    from ssmpc.control.linearization import make_casadi_linearizer, stage_block

    model = {"poly": PolynomialTestModel, "duffing": Duffing}[which]().fit()
    problem = make_problem(model, horizon=3, Q=np.eye(model.n_state_), Qf=np.eye(model.n_state_))
    n, m = model.n_state_, model.n_input_
    rng = np.random.default_rng(5)
    x, u = rng.normal(size=(2, n)), rng.uniform(0.5, 3.0, (2, m))
    F, A, B = make_linearizer(problem.discrete)(x, u)
    casadi_block = stage_block(make_casadi_linearizer(problem.discrete))
    generic_block = stage_block(make_linearizer(problem.discrete))
    for k in range(2):
        expected = np.concatenate([F[k][:, None], A[k], B[k]], axis=1)
        np.testing.assert_allclose(generic_block(x[k], u[k]), expected, rtol=1e-12, atol=1e-12)
        first = casadi_block(x[k], u[k])
        np.testing.assert_allclose(first, expected, rtol=1e-12, atol=1e-12)
        assert first.shape == (n, 1 + n + m)
    assert casadi_block(x[0], u[0]) is casadi_block(x[1], u[1])  # one buffer, reused
