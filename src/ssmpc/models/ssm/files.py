"""The SSM's fitted state in model files (``fitted_arrays`` / ``load_fitted``) and its summary:
the files mixin of :class:`~ssmpc.models.ssm.model.SSMModel`."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ssmpc.models.ssm.configuration import check_taus
from ssmpc.models.ssm.regression import max_real_eigenvalue
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMFiles"]


class SSMFiles(SSMState):
    """Model-file round trip and summary of the SSM."""

    # ------------------------------------------------------------------- files
    _ARRAYS: ClassVar[tuple[str, ...]] = (
        "equilibrium_",
        "input_offset_",
        "basis_",
        "embedding_offset_",
        "singular_values_",
        "state_scale_",
        "input_scale_",
        "measurement_scale_",
        "dynamics_coefficients_",
        "control_coefficients_",
        "decoder_coefficients_",
        "encoder_coefficients_",
    )

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values = {
            "measurement_names_": list(self.measurement_names_),
            "input_names_": list(self.input_names_),
            "n_state_": int(self.n_state_),
            "n_chart_": int(self.n_chart_),
            "input_lag_": float(self.input_lag_),
            "creep_time_constants_": [float(v) for v in self.creep_time_constants_],
            "input_features_": self._feature_kind,
            "n_input_": int(self.n_input_),
            "n_history_": int(self.n_history_),
            "dt_": float(self.dt_),
            "order_": int(self.order_),
            "alpha_": float(self.alpha_),
            "fit_info_": dict(self.fit_info_),
            "cv_": dict(self.cv_),
        }
        return values, {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}

    def load_fitted(self, values: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        missing = [name for name in self._ARRAYS if name not in arrays]
        if missing:
            raise KeyError(f"fitted arrays {missing} are missing")
        self.measurement_names_ = tuple(values["measurement_names_"])
        self.input_names_ = tuple(values["input_names_"])
        self.n_input_ = int(values["n_input_"])
        self.n_history_ = int(values["n_history_"])
        self.dt_ = float(values["dt_"])
        self.order_ = int(values["order_"])
        self.alpha_ = float(values["alpha_"])
        self.fit_info_ = dict(values.get("fit_info_", {}))
        self.cv_ = dict(values.get("cv_", {}))
        for name in self._ARRAYS:
            setattr(self, name, np.asarray(arrays[name], dtype=float))
        n = int(values["n_chart_"])
        self.n_chart_ = n
        self.input_lag_ = float(values["input_lag_"])
        features = values.get("input_features_", self.input_features)  # absent in older files
        if features not in ("linear", "abs"):
            raise ValueError(f"`input_features_` must be 'linear' or 'abs'; received {features!r}")
        self.input_features_ = features
        taus = values.get("creep_time_constants_", [])  # absent in files written before creep states
        check_taus("creep_time_constants_", taus)
        self.creep_time_constants_ = np.array(taus, dtype=float)
        channels = len(self.measurement_names_)
        expected = {
            "basis_": (channels * self.n_history_, n),
            "control_coefficients_": (n, self._n_features + self._n_creep),
            "equilibrium_": (channels,),
            "state_scale_": (n,),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"fitted array `{name}` must have shape {shape}; received {getattr(self, name).shape}"
                )
        self._build_libraries()
        if self.dynamics_coefficients_.shape != (n, self._dynamics_lib.n_features):
            raise ValueError(
                "fitted array `dynamics_coefficients_` must have shape "
                f"{(n, self._dynamics_lib.n_features)}; "
                f"received {self.dynamics_coefficients_.shape}"
            )
        total = n + self._n_lag + self._n_creep
        if int(values["n_state_"]) != total:
            raise ValueError(f"`n_state_` must be {total}; received {values['n_state_']}")
        self.n_state_ = total

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out.update(
            {
                "order": int(self.order_),
                "alpha": float(self.alpha_),
                "linear_eigenvalues": [[float(v.real), float(v.imag)] for v in self.linear_eigenvalues()],
                "max_real_eigenvalue": max_real_eigenvalue(self.linear_part_),
                "stabilized": bool(self.fit_info_.get("stabilized", False)),
                "linear_refit": bool(self.fit_info_.get("linear_refit", {}).get("chosen", False)),
                "n_chart": int(self.n_chart_),
                "input_lag_s": float(self.input_lag_),
                "creep_time_constants_s": [float(v) for v in self.creep_time_constants_],
                "n_creep": int(self._n_creep),
                "input_features": self._feature_kind,
            }
        )
        return out
