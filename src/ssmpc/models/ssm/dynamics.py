"""The SSM's reduced dynamics in model coordinates: ``rhs``, its Jacobians, the CasADi copy, and the
matrices R1 and C_r in physical units; the dynamics mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmpc.models.ssm.configuration import ABS_SMOOTHING
from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.input_path import input_feature_jacobian, input_feature_values
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMDynamics"]


class SSMDynamics(SSMState):
    """``x' = r(x) + C_r g(u or a) + sum_i C_i c_i`` with the lag and creep states' own rates."""

    def _build_libraries(self) -> None:
        if hasattr(self, "order_"):
            self._dynamics_lib = PolynomialFeatures(self.n_chart_, self.order_)
        self._decoder_lib = PolynomialFeatures(self.n_chart_, int(self.decoder_order))
        self._encoder_lib = PolynomialFeatures(len(self.measurement_names_), int(self.encoder_order))
        if hasattr(self, "control_coefficients_") and self.control_coefficients_.size:
            # quasi-static input states: the a that holds x at rest, G a = -A phi(x), least squares,
            # with G the static gain of the linear input terms (creep states at rest equal them)
            m, F = self.n_input_, self._n_features
            gain = self.control_coefficients_[:, :m].copy()
            for i in range(self._n_creep // max(F, 1)):
                gain += self.control_coefficients_[:, F + i * F : F + i * F + m]
            self._control_pinv = np.linalg.pinv(gain, rcond=1e-6)

    @property
    def _n_features(self) -> int:
        return self.n_input_ * (2 if self._feature_kind == "abs" else 1)

    @property
    def _feature_kind(self) -> str:
        return getattr(self, "input_features_", self.input_features)

    def _features(self, v: np.ndarray) -> np.ndarray:
        return input_feature_values(v, self._feature_kind)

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
        """C_r (n_chart_, n_input): dx/dt per unit of (u - input_offset_) (of the lagged input with a
        lag); with ``input_features="abs"`` the columns of the linear terms only."""
        self._check_fitted()
        linear = self.control_coefficients_[:, : self.n_input_]
        return self.state_scale_[:, None] * linear / self.input_scale_[None, :]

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

    def _states(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scaled chart coordinates, lag states, creep states) of full states (..., n_state_)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.n_state_,):
            raise ValueError(f"`x` must end with the {self.n_state_} model states; received shape {x.shape}")
        nc, nl = self.n_chart_, self._n_lag
        return x[..., :nc] / self.state_scale_, x[..., nc : nc + nl], x[..., nc + nl :]

    def _rhs_parts(
        self, x: np.ndarray, u: np.ndarray, jacobians: bool
    ) -> tuple[np.ndarray, Any, Any]:
        """rhs and, with ``jacobians``, (d rhs/dx, d rhs/du); batched over leading axes."""
        self._check_fitted()
        xs, a, c = self._states(x)
        us = self._inputs(u)
        s = self.state_scale_
        nc, nl, ncr, n, m = self.n_chart_, self._n_lag, self._n_creep, self.n_state_, self.n_input_
        batch = np.broadcast_shapes(xs.shape[:-1], us.shape[:-1])
        if jacobians:
            phi, dphi = self._dynamics_lib.transform_and_jacobian(xs)
        else:
            phi, dphi = self._dynamics_lib.transform(xs), None
        dxs = phi @ self.dynamics_coefficients_.T
        F = self._n_features
        drive = a if nl else us
        if m:
            dxs = dxs + self._features(drive) @ self.control_coefficients_[:, :F].T
        if ncr:
            dxs = dxs + c @ self.control_coefficients_[:, F:].T
        parts = [np.broadcast_to(dxs * s, batch + (nc,))]
        if nl:
            parts.append(np.broadcast_to((us - a) / self.input_lag_, batch + (nl,)))
        rates: Any = self._creep_rates if ncr else None
        if ncr:
            g = np.tile(self._features(us), len(self.creep_time_constants_))
            parts.append(np.broadcast_to((g - c) * rates, batch + (ncr,)))
        dx = np.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
        if not jacobians:
            return dx, None, None
        A = np.zeros(batch + (n, n))
        B = np.zeros(batch + (n, m))
        A[..., :nc, :nc] = (s[:, None] / s[None, :]) * (self.dynamics_coefficients_ @ dphi)
        if m:
            d_drive = s[:, None] * (
                self.control_coefficients_[:, :F] @ input_feature_jacobian(drive, self._feature_kind)
            )
            if nl:
                A[..., :nc, nc : nc + nl] = d_drive
                A[..., nc : nc + nl, nc : nc + nl] = -np.eye(m) / self.input_lag_
                B[..., nc : nc + nl, :] = np.diag(1.0 / (self.input_lag_ * self.input_scale_))
            else:
                B[..., :nc, :] = d_drive / self.input_scale_
        if ncr:
            A[..., :nc, nc + nl :] = s[:, None] * self.control_coefficients_[:, F:]
            A[..., nc + nl :, nc + nl :] = -np.diag(rates)
            dg = input_feature_jacobian(us, self._feature_kind) / self.input_scale_  # (..., F, m)
            dg = np.concatenate([dg] * len(self.creep_time_constants_), axis=-2)
            B[..., nc + nl :, :] = rates[:, None] * dg
        return dx, A, B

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

        nc, nl, ncr, m = self.n_chart_, self._n_lag, self._n_creep, self.n_input_
        F = self._n_features
        xs = casadi.vertcat(*[x[i] / float(self.state_scale_[i]) for i in range(nc)])
        phi = casadi.vertcat(*self._dynamics_lib.symbolic(xs))
        dxs = casadi.mtimes(casadi.DM(self.dynamics_coefficients_), phi)

        def features(v: Any) -> Any:
            if self._feature_kind == "abs":
                d = ABS_SMOOTHING
                return casadi.vertcat(v, *[casadi.sqrt(v[j] ** 2 + d**2) - d for j in range(m)])
            return v

        us: Any = None
        if m:
            us = casadi.vertcat(
                *[(u[j] - float(self.input_rest_[j])) / float(self.input_scale_[j]) for j in range(m)]
            )
            drive = casadi.vertcat(*[x[nc + j] for j in range(m)]) if nl else us
            dxs = dxs + casadi.mtimes(casadi.DM(self.control_coefficients_[:, :F]), features(drive))
        if ncr:
            c = casadi.vertcat(*[x[nc + nl + j] for j in range(ncr)])
            dxs = dxs + casadi.mtimes(casadi.DM(self.control_coefficients_[:, F:]), c)
        out = [dxs[i] * float(self.state_scale_[i]) for i in range(nc)]
        if nl:
            out += [(us[j] - x[nc + j]) / float(self.input_lag_) for j in range(m)]
        if ncr:
            g = features(us)
            rates = self._creep_rates
            out += [(g[j % F] - x[nc + nl + j]) * float(rates[j]) for j in range(ncr)]
        return casadi.vertcat(*out)

    @property
    def input_offset_(self) -> np.ndarray:
        """The rest input under its former name (kept for model files and older callers)."""
        return self.input_rest_

    @input_offset_.setter
    def input_offset_(self, value: np.ndarray) -> None:
        self.input_rest_ = value
