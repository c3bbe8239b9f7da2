"""The SSM's hyper-parameters: their allowed values, checks, and the configuration mixin of
:class:`~ssmpc.models.ssm.model.SSMModel` (``get_config`` and its validation)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ssmpc.models.ssm.embedding import DERIVATIVE_METHODS
from ssmpc.models.ssm.state import SSMState

__all__ = ["SSMConfiguration", "check_int", "check_positive"]

REFERENCE_ENCODERS = ("vz", "embedding")
CV_METRICS = ("prediction", "derivative")
CONTROL_FITS = ("simulation", "derivative")
EQUILIBRIA = ("decay_ends", "zero")
LINEAR_REFITS = ("none", "forced", "cv")
#: linear_refit="cv": the refit must lower the held-out forced cost by more than this fraction
LINEAR_REFIT_MARGIN = 0.05


def check_int(name: str, value: Any, low: int, high: int | None = None) -> None:
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"`{name}` must be an integer {bound}; received {value!r}")


def check_positive(name: str, value: Any, allow_zero: bool = True) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ValueError(
            f"`{name}` must be a finite number {'>= 0' if allow_zero else '> 0'}; received {value!r}"
        )


class SSMConfiguration(SSMState):
    """``get_config`` and ``_validate_config`` of the SSM (the hyper-parameters are set in its
    ``__init__``)."""

    # ------------------------------------------------------------------ config
    def get_config(self) -> dict[str, Any]:
        return {
            "n_state": self.n_state,
            "delays": self.delays,
            "order": self.order,
            "alpha": self.alpha,
            "decoder_order": self.decoder_order,
            "encoder_order": self.encoder_order,
            "control_alpha": self.control_alpha,
            "map_alpha": self.map_alpha,
            "min_damping": self.min_damping,
            "derivative": self.derivative,
            "control_fit": self.control_fit,
            "control_horizon": self.control_horizon,
            "decay_trim": self.decay_trim,
            "linear_refit": self.linear_refit,
            "reference_encoder": self.reference_encoder,
            "cv_metric": self.cv_metric,
            "energy": self.energy,
            "equilibrium": self.equilibrium,
            "equilibrium_samples": self.equilibrium_samples,
            "order_grid": [int(v) for v in self.order_grid],
            "alpha_grid": [float(v) for v in self.alpha_grid],
            "n_state_grid": [int(v) for v in self.n_state_grid],
        }

    def _validate_config(self) -> None:
        if not (self.n_state in ("svd", "cv") or isinstance(self.n_state, int | np.integer)):
            raise ValueError(f"`n_state` must be an integer >= 1, 'svd' or 'cv'; received {self.n_state!r}")
        if not isinstance(self.n_state, str):
            check_int("n_state", self.n_state, 1)
        check_int("delays", self.delays, 0)
        if self.order != "cv":
            check_int("order", self.order, 1, 7)
        if self.alpha != "cv":
            check_positive("alpha", self.alpha)
        check_int("decoder_order", self.decoder_order, 1, 7)
        check_int("encoder_order", self.encoder_order, 1, 7)
        check_positive("control_alpha", self.control_alpha)
        check_positive("map_alpha", self.map_alpha)
        if not (isinstance(self.min_damping, int | float) and 0 <= self.min_damping < 1):
            raise ValueError(f"`min_damping` must be a number in [0, 1); received {self.min_damping!r}")
        if self.derivative not in DERIVATIVE_METHODS:
            raise ValueError(
                f"`derivative` must be one of {DERIVATIVE_METHODS}; received {self.derivative!r}"
            )
        if self.control_horizon is not None:
            check_positive("control_horizon", self.control_horizon, allow_zero=False)
        check_positive("decay_trim", self.decay_trim)
        if self.linear_refit not in LINEAR_REFITS:
            raise ValueError(
                f"`linear_refit` must be one of {LINEAR_REFITS}; received {self.linear_refit!r}"
            )
        if self.linear_refit != "none" and self.control_fit != "simulation":
            raise ValueError(
                f"`linear_refit`={self.linear_refit!r} needs `control_fit`='simulation'; "
                f"received control_fit={self.control_fit!r}"
            )
        if self.control_fit not in CONTROL_FITS:
            raise ValueError(f"`control_fit` must be one of {CONTROL_FITS}; received {self.control_fit!r}")
        if self.reference_encoder not in REFERENCE_ENCODERS:
            raise ValueError(
                f"`reference_encoder` must be one of {REFERENCE_ENCODERS}; "
                f"received {self.reference_encoder!r}"
            )
        if self.cv_metric not in CV_METRICS:
            raise ValueError(f"`cv_metric` must be one of {CV_METRICS}; received {self.cv_metric!r}")
        if not (isinstance(self.energy, int | float) and 0 < self.energy <= 1):
            raise ValueError(f"`energy` must be a number in (0, 1]; received {self.energy!r}")
        if self.equilibrium not in EQUILIBRIA:
            raise ValueError(f"`equilibrium` must be one of {EQUILIBRIA}; received {self.equilibrium!r}")
        check_int("equilibrium_samples", self.equilibrium_samples, 1)
        for name, grid in (("order_grid", self.order_grid), ("n_state_grid", self.n_state_grid)):
            if len(grid) == 0:
                raise ValueError(f"`{name}` must hold at least one value; received {list(grid)!r}")
            for value in grid:
                check_int(f"{name}` entry `{value}", value, 1, 7 if name == "order_grid" else None)
        if len(self.alpha_grid) == 0:
            raise ValueError(f"`alpha_grid` must hold at least one value; received {list(self.alpha_grid)!r}")
        for alpha in self.alpha_grid:
            check_positive("alpha_grid", alpha)
