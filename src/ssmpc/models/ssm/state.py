"""What the mixins of :class:`~ssmpc.models.ssm.model.SSMModel` share: its hyper-parameters, its
fitted attributes and the methods one mixin calls on another, declared for type checkers only
(SSMModel's ``__init__`` and ``fit`` set them; at run time this class is empty)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ssmpc.models.base import SurrogateModel
    from ssmpc.models.ssm.features import PolynomialFeatures

    _Base = SurrogateModel
else:
    _Base = object

__all__ = ["SSMState"]


class SSMState(_Base):
    """The SSM's shared attributes (declarations only)."""

    if TYPE_CHECKING:
        # hyper-parameters (SSMModel.__init__)
        n_state: int | str
        delays: int
        order: int | str
        alpha: float | str
        decoder_order: int
        encoder_order: int
        control_alpha: float
        map_alpha: float
        min_damping: float
        derivative: str
        control_fit: str
        control_horizon: float | None
        decay_trim: float
        linear_refit: str
        reference_encoder: str
        cv_metric: str
        energy: float
        equilibrium: str
        equilibrium_samples: int
        order_grid: Sequence[int]
        alpha_grid: Sequence[float]
        n_state_grid: Sequence[int]
        # fitted (SSMModel.fit, load_fitted)
        n_chart_: int
        order_: int
        alpha_: float
        equilibrium_: np.ndarray
        basis_: np.ndarray
        embedding_offset_: np.ndarray
        singular_values_: np.ndarray
        state_scale_: np.ndarray
        input_scale_: np.ndarray
        measurement_scale_: np.ndarray
        dynamics_coefficients_: np.ndarray
        control_coefficients_: np.ndarray
        decoder_coefficients_: np.ndarray
        encoder_coefficients_: np.ndarray
        fit_info_: dict[str, Any]
        cv_: dict[str, Any]
        _dynamics_lib: PolynomialFeatures
        _decoder_lib: PolynomialFeatures
        _encoder_lib: PolynomialFeatures

        # methods one mixin calls on another
        @property
        def linear_part_(self) -> np.ndarray: ...
        def _inputs(self, u: np.ndarray) -> np.ndarray: ...
        def _decode_scaled(self, xs: np.ndarray) -> np.ndarray: ...
        def _build_libraries(self) -> None: ...
        def _block(self, x: np.ndarray, keep_index: bool = False) -> Any: ...
        def _chart(self, embedded: np.ndarray) -> np.ndarray: ...
        def linear_eigenvalues(self) -> np.ndarray: ...
        def _fit_control(
            self,
            library: PolynomialFeatures,
            coefficients: np.ndarray,
            forced_data: list[Any],
            refine: bool = True,
        ) -> Any: ...
        def _forced_data(self, forced: Any, forced_x: list[np.ndarray]) -> list[Any]: ...
