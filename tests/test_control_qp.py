"""The condensed QP solvers: box PDAS (with its fallback) and the Goldfarb-Idnani general QP."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.control.qp import QPStatus, solve_box_qp, solve_qp, solve_qp_dual


def random_qp(seed: int, n: int, cond: float = 1e3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.normal(size=(n, n)))
    H = Qm @ np.diag(np.logspace(0, np.log10(cond), n)) @ Qm.T
    h = rng.normal(scale=30.0, size=n)
    lb = rng.uniform(-2, 0, n)
    ub = lb + rng.uniform(0.1, 3, n)
    return 0.5 * (H + H.T), h, lb, ub


def reference_box(H: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Independent answer: bounded-variable least squares on the Cholesky factor."""
    L = np.linalg.cholesky(H)
    target = -np.linalg.solve(L, h)
    return scipy.optimize.lsq_linear(L.T, target, bounds=(lb, ub), method="bvls", tol=1e-14).x


def kkt_residual(H: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray, x: np.ndarray) -> float:
    """Projected-gradient optimality measure (0 exactly at the solution)."""
    g = H @ x + h
    return float(np.abs(x - np.clip(x - g, lb, ub)).max())


@pytest.mark.parametrize("seed", range(6))
def test_box_qp_matches_bvls(seed: int) -> None:
    H, h, lb, ub = random_qp(seed, 40)
    res = solve_box_qp(H, h, lb, ub)
    assert res.status is QPStatus.SOLVED
    np.testing.assert_allclose(res.x, reference_box(H, h, lb, ub), atol=1e-9)
    assert kkt_residual(H, h, lb, ub, res.x) < 1e-9
    assert np.all(res.x >= lb) and np.all(res.x <= ub)
    # the active set is reported exactly
    np.testing.assert_array_equal(res.x[res.active < 0], lb[res.active < 0])
    np.testing.assert_array_equal(res.x[res.active > 0], ub[res.active > 0])


def test_warm_start_with_the_solution_active_set_needs_one_factorisation() -> None:
    H, h, lb, ub = random_qp(3, 60)
    cold = solve_box_qp(H, h, lb, ub)
    warm = solve_box_qp(H, h, lb, ub, active=cold.active)
    assert cold.iterations > 1
    assert warm.iterations == 1
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-12)


def test_iteration_limit_falls_back_to_goldfarb_idnani() -> None:
    H, h, lb, ub = random_qp(4, 30)
    res = solve_box_qp(H, h, lb, ub, max_iterations=1)
    assert res.status is QPStatus.FALLBACK and res.ok
    np.testing.assert_allclose(res.x, reference_box(H, h, lb, ub), atol=1e-8)
    assert kkt_residual(H, h, lb, ub, res.x) < 1e-9


def test_cycling_pdas_ends_optimal_through_the_fallback() -> None:
    # an ill-conditioned case on which plain PDAS cycles (found by the property test below)
    H, h, lb, ub = random_qp(1582, 7, cond=1e4)
    res = solve_box_qp(H, h, lb, ub, active=np.zeros(7, np.int8))
    assert res.status is QPStatus.FALLBACK
    assert kkt_residual(H, h, lb, ub, res.x) < 1e-9


def test_indefinite_hessian_is_reported() -> None:
    H = np.diag([1.0, -1.0])
    res = solve_box_qp(H, np.zeros(2), -np.ones(2), np.ones(2))
    assert res.status is QPStatus.NOT_CONVEX and not res.ok
    assert np.all(np.abs(res.x) <= 1.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 25), guess=st.integers(-1, 1))
def test_box_qp_property_feasible_and_optimal(seed: int, n: int, guess: int) -> None:
    H, h, lb, ub = random_qp(seed, n, cond=1e4)
    res = solve_box_qp(H, h, lb, ub, active=np.full(n, guess, np.int8))
    assert res.ok
    assert np.all(res.x >= lb) and np.all(res.x <= ub)
    assert kkt_residual(H, h, lb, ub, res.x) < 1e-7 * max(1.0, np.abs(h).max())


def difference_rows(blocks: int, m: int) -> np.ndarray:
    n = blocks * m
    return (np.eye(n) - np.eye(n, k=-m))[m:]


@pytest.mark.parametrize("seed", range(4))
def test_general_qp_matches_casadi_qrqp(seed: int) -> None:
    ca = pytest.importorskip("casadi", reason="casadi is the test dependency for the reference QP")
    m, blocks = 4, 8
    H, h, lb, ub = random_qp(seed, m * blocks)
    lb, ub = np.tile(lb[:m], blocks), np.tile(ub[:m], blocks)  # the same box every stage: feasible
    C = difference_rows(blocks, m)
    r = np.full(C.shape[0], 0.3)
    res = solve_qp(H, h, lb, ub, C, -r, r)
    assert res.ok  # v = 0 may be infeasible here: then the dual method answers
    # re-centred at its solution (as the SQP re-linearises at its last iterate), the warm
    # working set is optimal at once
    x = res.x
    warm = solve_qp(
        H, h + H @ x, lb - x, ub - x, C, -r - C @ x, r - C @ x, active=res.active, active_rows=res.active_rows
    )
    assert warm.status is QPStatus.SOLVED and warm.iterations == 1
    np.testing.assert_allclose(warm.x, 0.0, atol=1e-9)
    v = ca.SX.sym("v", h.size)
    S = ca.nlpsol(
        "q",
        "ipopt",
        {"x": v, "f": 0.5 * ca.bilin(ca.DM(H), v, v) + ca.dot(ca.DM(h), v), "g": ca.mtimes(ca.DM(C), v)},
        {"print_time": False, "ipopt": {"print_level": 0, "tol": 1e-12, "sb": "yes"}},
    )
    ref = np.asarray(S(lbg=-r, ubg=r, lbx=lb, ubx=ub)["x"]).ravel()
    np.testing.assert_allclose(res.x, ref, atol=1e-7)
    assert np.all(np.abs(C @ res.x) <= r + 1e-10)


def test_general_qp_without_binding_rows_equals_the_box_qp() -> None:
    H, h, lb, ub = random_qp(7, 12)
    C = difference_rows(3, 4)
    res = solve_qp(H, h, lb, ub, C, np.full(8, -1e3), np.full(8, 1e3))
    np.testing.assert_allclose(res.x, solve_box_qp(H, h, lb, ub).x, atol=1e-10)


def test_general_qp_reports_infeasibility() -> None:
    H, h = np.eye(2), np.zeros(2)
    C = np.array([[1.0, -1.0]])
    res = solve_qp(H, h, np.zeros(2), np.ones(2), C, np.array([3.0]), np.array([4.0]))
    assert res.status is QPStatus.FAILED and not res.ok
    assert np.all((res.x >= 0) & (res.x <= 1))


def test_nonfinite_data_fail_cleanly() -> None:
    H, h, lb, ub = random_qp(8, 6)
    h[2] = np.nan
    empty = (np.zeros((0, 6)), np.zeros(0), np.zeros(0))
    for res in (
        solve_box_qp(H, h, lb, ub),
        solve_qp(H, h, lb, ub, *empty),
        solve_qp_dual(H, h, lb, ub, *empty),
    ):
        assert not res.ok
        assert np.all(np.isfinite(res.x)) and np.all(res.x >= lb) and np.all(res.x <= ub)


def test_primal_active_set_from_a_feasible_origin_matches_the_dual_method() -> None:
    m, blocks = 4, 10
    C = difference_rows(blocks, m)
    r = np.full(C.shape[0], 0.2)
    primal_solved = 0
    for seed in range(10, 18):
        H, h, lb, ub = random_qp(seed, m * blocks)
        lb, ub = np.minimum(lb, -0.05), np.maximum(ub, 0.05)  # v = 0 feasible: the primal method runs
        primal = solve_qp(H, h, lb, ub, C, -r, r)
        dual = solve_qp_dual(H, h, lb, ub, C, -r, r)
        assert primal.ok and dual.status is QPStatus.SOLVED
        np.testing.assert_allclose(primal.x, dual.x, atol=1e-9)
        primal_solved += primal.status is QPStatus.SOLVED
    # degenerate vertices (a bound and a rate row meeting) may hand a case to the dual method,
    # but the primal path must carry most of them
    assert primal_solved >= 5


@pytest.mark.parametrize("seed", range(6))
def test_ill_conditioned_box_qp_ends_in_the_primal_active_set_method_not_the_slow_dual(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A nearly singular Hessian (a tiny input weight: condition ~1e7) makes the warm-started PDAS
    cycle; the primal active-set method from its last guess then finds the dual method's solution,
    without calling it (it took 8-30 ms per QP on the spot task, the primal one 3-10)."""
    import ssmpc.control.qp as qp_module

    rng = np.random.default_rng(seed)
    n = 60
    B = rng.normal(size=(20, n))
    H = B.T @ B + 1e-5 * np.eye(n)
    h = 10.0 * rng.normal(size=n)
    lb, ub = -np.ones(n), np.ones(n)
    reference = qp_module.solve_qp_dual(H, h, lb, ub, np.zeros((0, n)), np.zeros(0), np.zeros(0))

    def refuse(*args, **kwargs):
        raise AssertionError("the dual fallback was called")

    monkeypatch.setattr(qp_module, "solve_qp_dual", refuse)
    result = qp_module.solve_box_qp(H, h, lb, ub, None)
    assert result.status is QPStatus.FALLBACK  # PDAS cycled
    assert np.all(result.x >= lb) and np.all(result.x <= ub)
    np.testing.assert_allclose(result.x, reference.x, atol=1e-7)
    np.testing.assert_array_equal(result.active, reference.active)
    objective = lambda v: 0.5 * v @ H @ v + h @ v  # noqa: E731
    assert objective(result.x) <= objective(reference.x) + 1e-9 * abs(objective(reference.x))
