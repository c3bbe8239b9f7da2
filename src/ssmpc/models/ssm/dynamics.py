"""The SSM's reduced dynamics in model coordinates: ``rhs``, its Jacobians, the CasADi copy, and the
matrices R1 and C_r in physical units; the dynamics mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMDynamics"]


class SSMDynamics(SSMState):
    """``x' = r(x) + C_r (u - u_rest)``: the state is the chart, the inputs act directly (the paper)."""

    def _build_libraries(self) -> None:
        if hasattr(self, "order_"):
            self._dynamics_lib = PolynomialFeatures(self.n_chart_, self.order_)
        self._decoder_lib = PolynomialFeatures(self.n_chart_, int(self.decoder_order))
        self._encoder_lib = PolynomialFeatures(len(self.measurement_names_), int(self.encoder_order))

    def _decode_scaled(self, xs: np.ndarray) -> np.ndarray:
        """Decoder on scaled states, relative to the equilibrium."""
        return self._decoder_lib.transform(xs) @ self.decoder_coefficients_.T

    @property
    def linear_part_(self) -> np.ndarray:
        """R1 in physical chart coordinates (n_chart_, n_chart_)."""
        self._check_fitted()
        s = self.state_scale_
        return s[:, None] * self.dynamics_coefficients_[:, : self.n_chart_] / s[None, :]

    @property
    def control_matrix_(self) -> np.ndarray:
        """C_r (n_chart_, n_input): dx/dt per unit of ``u - input_rest_``."""
        self._check_fitted()
        return self.state_scale_[:, None] * self.control_coefficients_ / self.input_scale_[None, :]

    def linear_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of R1 (1/s), sorted by imaginary part magnitude then real part."""
        values = np.linalg.eigvals(self.linear_part_)
        return values[np.lexsort((values.real, np.abs(values.imag)))]

    def _inputs(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.n_input_,):
            raise ValueError(
                f"`u` must end with {self.n_input_} inputs {list(self.input_names_)}; "
                f"received shape {u.shape}"
            )
        return (u - self.input_rest_) / self.input_scale_

    def _states(self, x: np.ndarray) -> np.ndarray:
        """Scaled chart coordinates of states (..., n_state_)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.n_state_,):
            raise ValueError(f"`x` must end with the {self.n_state_} model states; received shape {x.shape}")
        return x / self.state_scale_

    def _rhs_parts(self, x: np.ndarray, u: np.ndarray, jacobians: bool) -> tuple[np.ndarray, Any, Any]:
        """rhs and, with ``jacobians``, (d rhs/dx, d rhs/du); batched over leading axes."""
        self._check_fitted()
        xs = self._states(x)
        us = self._inputs(u)
        s = self.state_scale_
        n, m = self.n_state_, self.n_input_
        batch = np.broadcast_shapes(xs.shape[:-1], us.shape[:-1])
        if jacobians:
            phi, dphi = self._dynamics_lib.transform_and_jacobian(xs)
        else:
            phi, dphi = self._dynamics_lib.transform(xs), None
        dxs = phi @ self.dynamics_coefficients_.T
        if m:
            dxs = dxs + us @ self.control_coefficients_.T
        dx = np.broadcast_to(dxs * s, batch + (n,))
        if not jacobians:
            return dx, None, None
        A = np.broadcast_to((s[:, None] / s[None, :]) * (self.dynamics_coefficients_ @ dphi), batch + (n, n))
        B = np.broadcast_to(self.control_matrix_, batch + (n, m))
        return dx, np.array(A), np.array(B)

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._rhs_parts(x, u, jacobians=False)[0]

    def rhs_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, A, B = self._rhs_parts(x, u, jacobians=True)
        return A, B

    def rhs_and_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rhs, d rhs/dx, d rhs/du) in one pass: the MPC's lineariser calls this on the hot path."""
        return self._rhs_parts(x, u, jacobians=True)

    def rhs_symbolic(self, x: Any, u: Any) -> Any:
        """:meth:`rhs` on CasADi column vectors (n_state_ x 1, n_input_ x 1)."""
        self._check_fitted()
        import casadi

        n, m = self.n_state_, self.n_input_
        xs = casadi.vertcat(*[x[i] / float(self.state_scale_[i]) for i in range(n)])
        phi = casadi.vertcat(*self._dynamics_lib.symbolic(xs))
        dxs = casadi.mtimes(casadi.DM(self.dynamics_coefficients_), phi)
        if m:
            us = casadi.vertcat(
                *[(u[j] - float(self.input_rest_[j])) / float(self.input_scale_[j]) for j in range(m)]
            )
            dxs = dxs + casadi.mtimes(casadi.DM(self.control_coefficients_), us)
        return casadi.vertcat(*[dxs[i] * float(self.state_scale_[i]) for i in range(n)])

    @property
    def input_offset_(self) -> np.ndarray:
        """The rest input under its former name (kept for model files and older callers)."""
        return self.input_rest_

    @input_offset_.setter
    def input_offset_(self, value: np.ndarray) -> None:
        self.input_rest_ = value
