"""The SSM's fitted state in model files (``fitted_arrays`` / ``load_fitted``), the files of earlier
versions, and its summary: the files mixin of :class:`~ssmpc.models.ssm.model.SSMModel`.

Earlier versions gave the SSM an input lag, creep states and |u| input features of its own (the
hyper-parameters ``input_lag``, ``input_lag_grid``, ``creep_time_constants``, ``creep_grid``,
``input_features``; the fitted ``input_lag_``, ``creep_time_constants_``, ``input_features_``). They
are now the shared input path's (:class:`ssmpc.models.input_path.InputPathModel`). A file of such an
SSM still loads when it fitted none of them (lag 0, no creep states, linear features: the paper's
SSM); one that did raises an error naming the field: its states have no place in this version's
SSM, and the equivalent model is a refit (``ssmpc fit ssm`` puts the SSM behind the shared path).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ssmpc.models.ssm.regression import max_real_eigenvalue
from ssmpc.models.ssm.state import SSMState

__all__ = ["REMOVED_HYPER_PARAMETERS", "SSMFiles"]

#: Hyper-parameters of earlier versions' SSM that the shared input path now supplies; a model file's
#: configuration may hold them (whatever their values: what was fitted is checked in ``load_fitted``).
REMOVED_HYPER_PARAMETERS = (
    "input_lag",
    "input_lag_grid",
    "creep_time_constants",
    "creep_grid",
    "input_features",
)
#: How to get an equivalent of an SSM file with input add-ons of its own.
_REFIT = (
    "refit the model (`ssmpc fit ssm ...`, or `fit_model('ssm', decays, forced)`: the SSM behind the "
    "shared input path, which supplies the lag, the creep filters and the |u| features)"
)


def _check_removed_values(values: dict[str, Any]) -> None:
    """A ValueError naming the first fitted input add-on of an earlier version the file holds."""
    lag = values.get("input_lag_", 0.0)
    if not (isinstance(lag, int | float) and not isinstance(lag, bool) and lag == 0):
        raise ValueError(
            f"value `input_lag_` must be 0 (this version's SSM has no input lag of its own); the file "
            f"has {lag!r}: {_REFIT}"
        )
    taus = values.get("creep_time_constants_", [])
    if not (isinstance(taus, list) and not taus):
        raise ValueError(
            f"value `creep_time_constants_` must be [] (this version's SSM has no creep states of its "
            f"own); the file has {taus!r}: {_REFIT}"
        )
    features = values.get("input_features_", "linear")
    if features != "linear":
        raise ValueError(
            f"value `input_features_` must be 'linear' (this version's SSM takes its inputs as they "
            f"are); the file has {features!r}: {_REFIT}"
        )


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

    @classmethod
    def upgrade_config(cls, config: dict[str, Any]) -> dict[str, Any]:
        """A file's configuration without the hyper-parameters of earlier versions' own input
        add-ons (:data:`REMOVED_HYPER_PARAMETERS`; the fitted values decide whether the file loads)."""
        fixed = {  # values that fixed an add-on in the file's configuration (not left to a search)
            "input_lag": isinstance(config.get("input_lag"), int | float) and config["input_lag"] > 0,
            "creep_time_constants": isinstance(config.get("creep_time_constants"), list | tuple)
            and len(config["creep_time_constants"]) > 0,
            "input_features": config.get("input_features") == "abs",
        }
        for name, used in fixed.items():
            if used:
                raise ValueError(
                    f"this SSM file was written by an earlier ssmpc whose SSM had its own `{name}`; this "
                    f"version expects none (the shared input path supplies it); the file has "
                    f"{name}={config[name]!r}. Refit with `ssmpc fit ssm` (the SSM behind the shared path)"
                )
        return {k: v for k, v in config.items() if k not in REMOVED_HYPER_PARAMETERS}

    def fitted_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._check_fitted()
        values = {
            "measurement_names_": list(self.measurement_names_),
            "input_names_": list(self.input_names_),
            "n_state_": int(self.n_state_),
            "n_chart_": int(self.n_chart_),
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
        _check_removed_values(values)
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
        channels = len(self.measurement_names_)
        expected = {
            "basis_": (channels * self.n_history_, n),
            "control_coefficients_": (n, self.n_input_),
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
        if int(values["n_state_"]) != n:
            raise ValueError(
                f"value `n_state_` must be {n} (the chart dimension); received {values['n_state_']}"
            )
        self.n_state_ = n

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
            }
        )
        return out
