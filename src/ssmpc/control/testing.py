"""Small synthetic surrogate models with known dynamics, for tests and the default MPC benchmark.

* :class:`PolynomialTestModel` - continuous-time, 3 states, 4 cable tensions: a lightly damped
  3.3 Hz mode pair (damping ratio 0.09) and a slow real mode, with quadratic and cubic terms.
  It is stable at rest (``x = 0`` at ``u = u_rest``) and implements the whole
  :class:`~ssmpc.models.SurrogateModel` interface including :meth:`rhs_symbolic`.
* :class:`LinearTestModel` - discrete-time linear model ``z+ = A z + B (u - u_rest)`` (the shape
  of a linear Koopman model), the exact discretisation of a stable continuous system.

Both "fit" without data: ``fit()`` builds the fitted arrays from the hyper-parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.linalg

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel

__all__ = [
    "PolynomialTestModel",
    "LinearTestModel",
    "TRACKER_CHANNELS",
    "CABLE_NAMES",
    "assert_dynamics_derivatives",
]

TRACKER_CHANNELS = ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")
CABLE_NAMES = ("cable_0", "cable_1", "cable_2", "cable_3")


def assert_dynamics_derivatives(
    model: SurrogateModel, x: np.ndarray, u: np.ndarray, symbolic_rtol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Check a model's dynamics Jacobians at ``(x, u)`` (``rhs`` or ``transition``, by its time
    domain) against central differences, their batched form, and the CasADi copy of the dynamics and
    its Jacobians; returns ``(A, B)``. Raises AssertionError where they disagree."""
    import casadi

    continuous = model.time_domain == "continuous"
    f = model.rhs if continuous else model.transition
    jacobians = model.rhs_jacobians if continuous else model.transition_jacobians
    A, B = jacobians(x, u)
    h = 1e-6
    numeric_A = np.column_stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(x.size)])
    numeric_B = np.column_stack([(f(x, u + h * e) - f(x, u - h * e)) / (2 * h) for e in np.eye(u.size)])
    np.testing.assert_allclose(A, numeric_A, atol=1e-6 * max(1.0, np.abs(numeric_A).max()))
    np.testing.assert_allclose(B, numeric_B, atol=1e-6 * max(1.0, np.abs(numeric_B).max()))
    Ab, Bb = jacobians(np.stack([x, x]), u)  # batched: a leading axis of two states
    np.testing.assert_allclose(Ab[1], A)
    np.testing.assert_allclose(Bb[0], B)
    xs, us = casadi.SX.sym("x", model.n_state_), casadi.SX.sym("u", model.n_input_)
    expression = model.rhs_symbolic(xs, us) if continuous else model.transition_symbolic(xs, us)
    function = casadi.Function(
        "f", [xs, us], [expression, casadi.jacobian(expression, xs), casadi.jacobian(expression, us)]
    )
    value, sym_A, sym_B = (np.asarray(v, float) for v in function(x, u))
    np.testing.assert_allclose(value.ravel(), f(x, u), rtol=symbolic_rtol, atol=1e-9)
    np.testing.assert_allclose(sym_A, A, rtol=symbolic_rtol, atol=1e-9)
    np.testing.assert_allclose(sym_B, B, rtol=symbolic_rtol, atol=1e-9)
    return A, B


def _decoder(n_state: int) -> tuple[np.ndarray, np.ndarray]:
    """A fixed full-column-rank linear map state -> the six tracker channels (and the rest offset)."""
    C = np.zeros((6, n_state))
    for i in range(n_state):
        C[(i + 1) % 3, i] = 1.0  # tip_y, tip_z, tip_x, ...
        C[3 + (i + 1) % 3, i] = 1.0 + 0.02 * (i + 1)
    offset = np.array([100.0, 0.0, 0.0, 101.0, 0.0, 0.0])
    return C, offset


class _TestModelBase(SurrogateModel):
    """Encode/decode and file handling shared by the synthetic models."""

    virtual_inputs_unsupported: ClassVar[str | None] = (
        "its four cable inputs are fixed by its hyper-parameters, not fitted"
    )

    def encode(self, window: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        self._check_fitted()
        window = np.asarray(window, dtype=float)
        if window.ndim != 2 or window.shape != (self.n_history_, 6):
            raise ValueError(f"`window` must have shape ({self.n_history_}, 6); received {window.shape}")
        return self.encoder_ @ (window[-1] - self.decoder_offset_)

    def decode(self, x: np.ndarray) -> np.ndarray:
        self._check_fitted()
        return np.asarray(x, dtype=float) @ self.decoder_.T + self.decoder_offset_

    def _set_common(self, n_state: int, dt: float) -> None:
        C, offset = _decoder(n_state)
        self.decoder_ = C
        self.decoder_offset_ = offset
        self.encoder_ = np.linalg.pinv(C)
        self.measurement_names_ = TRACKER_CHANNELS
        self.input_names_ = CABLE_NAMES
        self.n_state_ = n_state
        self.n_input_ = len(CABLE_NAMES)
        self.n_history_ = 1
        self.dt_ = float(dt)

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        return {}, {}

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.fit()


class PolynomialTestModel(_TestModelBase):
    """dx/dt = A x + B (u - u_rest) + quadratic(x) + cubic(x), 3 states, 4 inputs.

    ``A`` has the eigenvalues ``-zeta w +- i w sqrt(1 - zeta^2)`` (``w = 2 pi frequency``) and
    ``-slow_rate``. The input matrix has rank 3: the tension pattern (+1, -1, +1, -1) (all
    cables pulling against each other) does not move the state, so an MPC on this model
    needs a small input weight to make the inputs unique.
    """

    kind: ClassVar[str] = "polynomial-test"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "continuous"

    def __init__(
        self,
        frequency: float = 3.3,
        damping: float = 0.09,
        slow_rate: float = 1.5,
        input_gain: float = 12.0,
        quadratic: float = 1.5,
        cubic: float = 0.4,
        u_rest: float = 0.5,
        dt: float = 0.025,
    ) -> None:
        self.frequency = frequency
        self.damping = damping
        self.slow_rate = slow_rate
        self.input_gain = input_gain
        self.quadratic = quadratic
        self.cubic = cubic
        self.u_rest = u_rest
        self.dt = dt

    def _fit(
        self, decays: Sequence[Trajectory] = (), forced: Sequence[Trajectory] = ()
    ) -> PolynomialTestModel:
        """Build the dynamics from the hyper-parameters (the data are ignored)."""
        for name in ("frequency", "slow_rate", "input_gain", "dt"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a positive number; received {value!r}")
        if not (isinstance(self.damping, int | float) and 0 < self.damping < 1):
            raise ValueError(f"`damping` must be in (0, 1); received {self.damping!r}")
        w = 2.0 * math.pi * self.frequency
        sigma, wd = self.damping * w, w * math.sqrt(1.0 - self.damping**2)
        self.A_ = np.array([[-sigma, wd, 0.0], [-wd, -sigma, 0.0], [0.0, 0.0, -self.slow_rate]])
        g = self.input_gain
        self.B_ = (
            np.array([[g, 0.0, -g, 0.0], [0.0, g, 0.0, -g], [0.2 * g, 0.2 * g, 0.2 * g, 0.2 * g]])
            * np.array([1.0, 1.0, self.slow_rate / 10.0])[:, None]
        )
        self.input_rest_ = np.full(4, float(self.u_rest))
        self._build_coefficients()
        self._input_jacobians: dict[tuple[int, ...], np.ndarray] = {}  # read-only views of B_ per batch
        self._ones: dict[tuple[int, ...], np.ndarray] = {}
        self._set_common(3, self.dt)
        return self

    # f(x, u) = W @ [x, x (x) x, x (x) x (x) x, u] + b0 with the monomial coefficients in W:
    # quadratic q * [x0 x2, x1 x2, x0^2 + x1^2], cubic -c |x|^2 x; few NumPy calls per batch.
    def _build_coefficients(self) -> None:
        n, q, c = 3, self.quadratic, self.cubic
        P2 = np.zeros((n, n, n))
        P2[0, 0, 2] = P2[1, 1, 2] = P2[2, 0, 0] = P2[2, 1, 1] = q
        P3 = np.zeros((n, n, n, n))
        for i in range(n):
            for a in range(n):
                P3[i, a, a, i] = -c
        self.P2_, self.P3_ = P2, P3
        self.W_ = np.hstack([self.A_, P2.reshape(n, n * n), P3.reshape(n, n**3), self.B_]).T.copy()
        self.b0_ = -self.B_ @ self.input_rest_
        T1 = np.einsum("ijb->bij", P2) + np.einsum("ibj->bij", P2)
        T2 = np.einsum("ijab->abij", P3) + np.einsum("iajb->abij", P3) + np.einsum("iabj->abij", P3)
        self.T_ = np.vstack([T1.reshape(n, n * n), T2.reshape(n * n, n * n)])
        A_row = self.A_.reshape(1, n * n)
        self.Tc_ = np.hstack(
            [
                np.vstack([A_row, T1.reshape(n, n * n), T2.reshape(n * n, n * n)]),
                np.vstack([A_row, T1.reshape(n, n * n) / 2.0, T2.reshape(n * n, n * n) / 3.0]),
            ]
        )

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = x.shape[:-1]
        if batch != u.shape[:-1]:
            batch = np.broadcast_shapes(batch, u.shape[:-1])
            x, u = np.broadcast_to(x, batch + (3,)), np.broadcast_to(u, batch + (4,))
        xx = (x[..., :, None] * x[..., None, :]).reshape(batch + (9,))
        xxx = (xx[..., :, None] * x[..., None, :]).reshape(batch + (27,))
        return np.concatenate([x, xx, xxx, u], axis=-1) @ self.W_ + self.b0_

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        batch = x.shape[:-1]
        ushape = np.shape(u)[:-1]
        if batch != ushape:
            batch = np.broadcast_shapes(batch, ushape)
            x = np.broadcast_to(x, batch + (3,))
        xx = (x[..., :, None] * x[..., None, :]).reshape(batch + (9,))
        J = (np.concatenate([x, xx], axis=-1) @ self.T_).reshape(batch + (3, 3))
        J += self.A_
        B = self._input_jacobians.get(batch)
        if B is None:
            B = self._input_jacobians[batch] = np.broadcast_to(self.B_, batch + (3, 4))
        return J, B

    def rhs_and_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rhs, df/dx, df/du) in one pass (optional fast path for the MPC's linearisation).

        Uses Euler's identity for homogeneous polynomials: with ``J2``, ``J3`` the Jacobians of
        the quadratic and cubic parts, ``f = (A + J2 / 2 + J3 / 3) x + B (u - u_rest)``, so one
        product with the stacked Jacobian coefficients gives both ``df/dx`` and ``f``.
        """
        batch = x.shape[:-1]
        ones = self._ones.get(batch)
        if ones is None:
            ones = self._ones[batch] = np.ones(batch + (1,))
        xx = (x[..., :, None] * x[..., None, :]).reshape(batch + (9,))
        JJ = np.concatenate([ones, x, xx], axis=-1) @ self.Tc_
        J = JJ[..., :9].reshape(batch + (3, 3))
        f = (JJ[..., 9:].reshape(batch + (3, 3)) @ x[..., None])[..., 0]
        f += u @ self.B_.T
        f += self.b0_
        B = self._input_jacobians.get(batch)
        if B is None:
            B = self._input_jacobians[batch] = np.broadcast_to(self.B_, batch + (3, 4))
        return f, J, B

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        import casadi as ca

        # the compact formula (no structural zeros), so that CasADi is timed on a lean graph
        A, B = ca.sparsify(ca.DM(self.A_)), ca.sparsify(ca.DM(self.B_))
        q, c = self.quadratic, self.cubic
        quad = ca.vertcat(x[0] * x[2], x[1] * x[2], x[0] * x[0] + x[1] * x[1])
        r2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
        return ca.mtimes(A, x) + ca.mtimes(B, u) + ca.DM(self.b0_) + q * quad - c * r2 * x

    def get_config(self) -> dict[str, Any]:
        return {
            "frequency": self.frequency,
            "damping": self.damping,
            "slow_rate": self.slow_rate,
            "input_gain": self.input_gain,
            "quadratic": self.quadratic,
            "cubic": self.cubic,
            "u_rest": self.u_rest,
            "dt": self.dt,
        }


class LinearTestModel(_TestModelBase):
    """Discrete-time linear model z+ = A z + B (u - u_rest) at ``dt`` (Koopman-shaped), 4 inputs.

    ``A = expm(Ac dt)`` of a block-diagonal stable ``Ac`` with ``n_state // 2`` lightly damped
    mode pairs (frequencies spread from ``frequency``) and a real mode if ``n_state`` is odd.
    """

    kind: ClassVar[str] = "linear-test"
    time_domain: ClassVar[Literal["continuous", "discrete"]] = "discrete"

    def __init__(
        self,
        n_state: int = 6,
        frequency: float = 3.3,
        damping: float = 0.09,
        input_gain: float = 12.0,
        u_rest: float = 0.5,
        dt: float = 0.025,
        seed: int = 0,
    ) -> None:
        self.n_state = n_state
        self.frequency = frequency
        self.damping = damping
        self.input_gain = input_gain
        self.u_rest = u_rest
        self.dt = dt
        self.seed = seed

    def _fit(self, decays: Sequence[Trajectory] = (), forced: Sequence[Trajectory] = ()) -> LinearTestModel:
        """Build A and B from the hyper-parameters (the data are ignored)."""
        if not (isinstance(self.n_state, int) and self.n_state >= 1):
            raise ValueError(f"`n_state` must be an integer >= 1; received {self.n_state!r}")
        n = self.n_state
        Ac = np.zeros((n, n))
        for k in range(n // 2):
            w = 2.0 * math.pi * self.frequency * (1.0 + 0.7 * k)
            sigma, wd = self.damping * w, w * math.sqrt(1.0 - self.damping**2)
            Ac[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = [[-sigma, wd], [-wd, -sigma]]
        if n % 2:
            Ac[-1, -1] = -1.5
        rng = np.random.default_rng(self.seed)
        Bc = self.input_gain * rng.uniform(-1.0, 1.0, size=(n, 4))
        # exact zero-order-hold discretisation
        blk = np.zeros((n + 4, n + 4))
        blk[:n, :n], blk[:n, n:] = Ac * self.dt, Bc * self.dt
        E = scipy.linalg.expm(blk)
        self.A_, self.B_ = E[:n, :n], E[:n, n:]
        self.input_rest_ = np.full(4, float(self.u_rest))
        self._set_common(n, self.dt)
        return self

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(x, float) @ self.A_.T + (np.asarray(u, float) - self.input_rest_) @ self.B_.T

    def transition_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        batch = np.broadcast_shapes(np.shape(x)[:-1], np.shape(u)[:-1])
        return np.broadcast_to(self.A_, batch + self.A_.shape), np.broadcast_to(
            self.B_, batch + self.B_.shape
        )

    def transition_symbolic(self, x: Any, u: Any) -> Any:
        import casadi as ca

        return ca.mtimes(ca.DM(self.A_), x) + ca.mtimes(ca.DM(self.B_), u - ca.DM(self.input_rest_))

    def get_config(self) -> dict[str, Any]:
        return {
            "n_state": self.n_state,
            "frequency": self.frequency,
            "damping": self.damping,
            "input_gain": self.input_gain,
            "u_rest": self.u_rest,
            "dt": self.dt,
            "seed": self.seed,
        }
