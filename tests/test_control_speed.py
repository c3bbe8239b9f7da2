"""The fast RTI path: the derivatives chosen by ``"auto"``, the buffered CasADi evaluation and the
banded condensing, each against a plain reference computation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.control import MPCController, MPCProblem, SQPSolver
from ssmpc.control.linearization import (
    c_compiler,
    casadi_applies,
    choose_linearizer,
    make_casadi_linearizer,
    make_linearizer,
)
from ssmpc.control.testing import LinearTestModel, PolynomialTestModel

DT = 0.025


@pytest.fixture(scope="module")
def poly() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


class NumericOverride(PolynomialTestModel):
    """Changes the numbers (a 10 % stronger drift) but not the symbols: "auto" must keep NumPy."""

    kind = "numeric-override-test"

    def rhs(self, x, u):  # type: ignore[override]
        return 1.1 * super().rhs(x, u)

    def rhs_jacobians(self, x, u):  # type: ignore[override]
        A, B = super().rhs_jacobians(x, u)
        return 1.1 * A, 1.1 * B

    def rhs_and_jacobians(self, x, u):  # type: ignore[override]
        f, A, B = super().rhs_and_jacobians(x, u)
        return 1.1 * f, 1.1 * A, 1.1 * B


class WrongSymbols(PolynomialTestModel):
    """Symbols defined in the same class as the numbers but inconsistent with them."""

    kind = "wrong-symbols-test"

    def rhs(self, x, u):  # type: ignore[override]
        return super().rhs(x, u)

    def rhs_jacobians(self, x, u):  # type: ignore[override]
        return super().rhs_jacobians(x, u)

    def rhs_and_jacobians(self, x, u):  # type: ignore[override]
        return super().rhs_and_jacobians(x, u)

    def rhs_symbolic(self, x, u):  # type: ignore[override]
        return 2.0 * super().rhs_symbolic(x, u)


#: what ``derivatives="auto"`` picks for a consistent symbolic model on this machine
AUTO = "casadi-jit" if c_compiler() else "casadi"


def problem_of(model, horizon: int = 6, **kwargs) -> MPCProblem:
    n = model.n_state_
    return MPCProblem(model, DT, horizon=horizon, **{"Q": np.eye(n), "Qf": 5 * np.eye(n), **kwargs})


# ------------------------------------------------------------------ derivatives
def test_auto_takes_casadi_for_consistent_symbolic_models(poly: PolynomialTestModel) -> None:
    assert casadi_applies(poly) and casadi_applies(LinearTestModel().fit())
    assert SQPSolver(problem_of(poly)).derivatives_ == AUTO
    assert SQPSolver(problem_of(LinearTestModel().fit())).derivatives_ == AUTO
    assert SQPSolver(problem_of(poly), derivatives="numpy").derivatives_ == "numpy"


@pytest.mark.parametrize("cls", [NumericOverride, WrongSymbols], ids=["numeric-override", "wrong-symbols"])
def test_auto_keeps_numpy_when_the_symbols_do_not_match_the_numbers(cls: type) -> None:
    model = cls().fit()
    solver = SQPSolver(problem_of(model))
    assert solver.derivatives_ == "numpy"
    # and its plan is the one of the NumPy derivatives (not of the symbols)
    x_ref = np.tile([0.5, -0.2, 0.1], (7, 1))
    ours = solver.solve(np.zeros(3), x_ref).u
    numpy_plan = SQPSolver(problem_of(model), derivatives="numpy").solve(np.zeros(3), x_ref).u
    np.testing.assert_array_equal(ours, numpy_plan)


def test_an_instance_attribute_override_keeps_numpy(poly: PolynomialTestModel) -> None:
    model = PolynomialTestModel().fit()
    model.rhs = lambda x, u: PolynomialTestModel.rhs(model, x, u)  # type: ignore[method-assign]
    assert not casadi_applies(model)
    assert choose_linearizer(problem_of(model).discrete, "auto")[1] == "numpy"


def test_unknown_derivatives_are_rejected(poly: PolynomialTestModel) -> None:
    with pytest.raises(
        ValueError, match="`derivatives` must be 'auto', 'numpy', 'casadi' or 'casadi-jit'; received 'jit'"
    ):
        choose_linearizer(problem_of(poly).discrete, "jit")


@pytest.mark.skipif(c_compiler() is None, reason="CasADi's JIT needs a C compiler (cc or gcc) on the PATH")
def test_jit_compiled_derivatives_are_the_same_numbers_and_compiled_once(poly: PolynomialTestModel) -> None:
    from ssmpc.control import linearization

    discrete = problem_of(poly).discrete
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=(9, 3)), rng.uniform(0.3, 1.5, size=(9, 4))
    plain = make_casadi_linearizer(discrete)(x, u)
    compiled = make_casadi_linearizer(discrete, jit=True)(x, u)
    for a, b in zip(plain, compiled, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    cached = len(linearization._JIT_CACHE)
    make_casadi_linearizer(discrete, jit=True)  # the same model again: no new compilation
    assert len(linearization._JIT_CACHE) == cached
    assert SQPSolver(problem_of(poly), derivatives="casadi-jit").derivatives_ == "casadi-jit"


@pytest.mark.parametrize("batch", [(), (1,), (7,), (2, 3)])
def test_buffered_casadi_linearizer_matches_numpy_for_any_batch(poly: PolynomialTestModel, batch) -> None:
    discrete = problem_of(poly).discrete
    rng = np.random.default_rng(len(batch))
    x, u = rng.normal(size=batch + (3,)), rng.uniform(0.5, 8.0, batch + (4,))
    compiled, numeric = make_casadi_linearizer(discrete), make_linearizer(discrete)
    first = compiled(x, u)
    for ours, theirs in zip(first, numeric(x, u), strict=True):
        assert ours.shape == theirs.shape
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)
    # results are not overwritten by the next call (the buffers are copied out)
    kept = [a.copy() for a in first]
    compiled(x + 1.0, u)
    for a, b in zip(first, kept, strict=True):
        np.testing.assert_array_equal(a, b)


def test_casadi_linearizer_broadcasts_one_input_over_the_batch(poly: PolynomialTestModel) -> None:
    discrete = problem_of(poly).discrete
    x, u = np.random.default_rng(1).normal(size=(5, 3)), np.array([1.0, 2.0, 3.0, 4.0])
    for ours, theirs in zip(
        make_casadi_linearizer(discrete)(x, u), make_linearizer(discrete)(x, np.tile(u, (5, 1))), strict=True
    ):
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ condensing
def dense_qp(solver: SQPSolver, xbar: np.ndarray, ubar: np.ndarray, x_ref: np.ndarray):
    """The condensed QP built the textbook way: G by explicit transition products, W dense."""
    p = solver.problem
    N, n, m = p.horizon, p.n_state, p.n_input
    F, A, B = make_linearizer(p.discrete)(xbar[:-1], ubar)
    G = np.zeros((N * n, N * m))
    e = np.zeros((N, n))
    for i in range(N):
        c_i = F[i] - x_ref[i + 1] - (A[i] @ (xbar[i] - x_ref[i]) if i else 0.0)
        e[i] = c_i + (A[i] @ e[i - 1] if i else 0.0)
        for j in range(i + 1):
            Phi = np.eye(n)
            for k in range(j + 1, i + 1):
                Phi = A[k] @ Phi
            G[i * n : (i + 1) * n, j * m : (j + 1) * m] = Phi @ B[j]
    W = np.zeros((N * n, N * n))
    for i in range(N):
        W[i * n : (i + 1) * n, i * n : (i + 1) * n] = p.Qf if i == N - 1 else p.Q
    Rw = solver._R_no_prev
    H = G.T @ W @ G + Rw
    h = G.T @ W @ e.reshape(-1) + Rw @ ubar.reshape(-1) - solver._c_rest
    return H, h, G, e


@settings(max_examples=25, deadline=None)
@given(
    horizon=st.integers(1, 21),
    weights=st.sampled_from(["identity", "diagonal", "full", "masked", "masked-middle", "rank-one"]),
    seed=st.integers(0, 2**16),
)
def test_banded_condensing_equals_the_dense_construction(horizon: int, weights: str, seed: int) -> None:
    check_condensing(horizon, weights, seed)


@pytest.mark.parametrize("horizon", [30, 50])
def test_chunked_hessian_at_long_horizons(horizon: int) -> None:
    check_condensing(horizon, "full", horizon)
    check_condensing(horizon, "identity", horizon + 1)
    check_condensing(horizon, "masked", horizon + 2)


def test_untracked_states_add_no_rows_to_the_hessian_product(poly: PolynomialTestModel) -> None:
    assert (
        SQPSolver(problem_of(poly, Q=np.diag([1.0, 0.0, 2.0]), Qf=np.diag([1.0, 0.0, 0.0])))._Z.shape[1] == 2
    )
    assert (
        SQPSolver(problem_of(poly, Q=np.diag([0.0, 0.0, 2.0]), Qf=np.diag([0.0, 0.0, 9.0])))._Z.shape[1] == 1
    )
    v = np.array([1.0, -2.0, 0.5])
    assert SQPSolver(problem_of(poly, Q=np.outer(v, v), Qf=np.outer(v, v)))._Z.shape[1] == 1


def check_condensing(horizon: int, weights: str, seed: int) -> None:
    model = PolynomialTestModel().fit()
    v = np.array([1.0, -2.0, 0.5])
    Q = {
        "identity": np.eye(3),
        "diagonal": np.diag([2.0, 0.5, 3.0]),
        "full": np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 1.5]]),
        # untracked states (a zero diagonal, e.g. input-lag states) and a rank-one weight
        "masked": np.diag([2.0, 0.0, 3.0]),
        "masked-middle": np.diag([0.0, 1.5, 0.0]),
        "rank-one": np.outer(v, v),
    }[weights]
    problem = MPCProblem(model, DT, horizon=horizon, Q=Q, Qf=4.0 * Q, R=1e-3, R_rate=1e-3)
    solver = SQPSolver(problem, derivatives="numpy")
    rng = np.random.default_rng(seed)
    # two calls: the buffers are reused without zeroing, the second result must not see the first
    for _ in range(2):
        xbar = rng.normal(size=(horizon + 1, 3))
        ubar = rng.uniform(0.5, 8.0, (horizon, 4))
        x_ref = rng.normal(size=(horizon + 1, 3))
        solver._condense(xbar, ubar, x_ref)
        H, h = solver._qp_data(ubar, None)
        H_ref, h_ref, G, e = dense_qp(solver, xbar, ubar, x_ref)
        scale = 1.0 + np.abs(H_ref).max()
        np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-11 * (1.0 + np.abs(h_ref).max()))
        du = rng.normal(size=(horizon, 4))
        np.testing.assert_allclose(
            solver._predict(du), (G @ du.reshape(-1)).reshape(horizon, 3) + e, rtol=0, atol=1e-11 * scale
        )


def test_nonfinite_linearisation_does_not_poison_the_next_solve(poly: PolynomialTestModel) -> None:
    problem = problem_of(poly, horizon=9)
    solver = SQPSolver(problem, derivatives="numpy")
    x_ref = np.tile([0.5, -0.2, 0.1], (10, 1))
    clean = solver.solve(np.zeros(3), x_ref).u
    bad = np.full((10, 3), np.nan)
    assert not solver.solve(np.zeros(3), x_ref, x_init=bad).status.ok
    np.testing.assert_array_equal(solver.solve(np.zeros(3), x_ref).u, clean)


def test_rti_plans_are_the_same_with_either_derivatives(poly: PolynomialTestModel) -> None:
    problem = problem_of(poly, horizon=20, R_rate=1e-3)
    fast, plain = MPCController(problem), MPCController(problem, derivatives="numpy")
    assert fast.solver.derivatives_ == AUTO and plain.solver.derivatives_ == "numpy"
    t = np.arange(80) * DT
    ref = np.stack([2 * np.sin(1.5 * t), 1.5 * np.cos(1.5 * t), 1 + 0.5 * np.sin(3 * t)], axis=1)
    ref = np.vstack([ref, np.repeat(ref[-1:], 21, axis=0)])
    x = np.zeros(3)
    for k in range(60):
        a, b = fast.step(x, ref[k : k + 21]), plain.step(x, ref[k : k + 21])
        np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=1e-9)
        x = problem.discrete.step(x, a.u)
