"""The hyper-parameters and input paths every design's models are fitted with (reproduce, sweep,
``ssmpc fit``, :func:`ssmpc.models.delay.fit_model`).

SSM: the delay-embedding encoder also maps the reference (the paper's non-delayed v_z cannot see
velocities); C_r refined by the forced runs' simulation error (the class default); the inputs through
the full shared input path (:data:`INPUT_PATH_DEFAULTS`: dead time and a first-order lag chosen
together, |u| features by the signed-inputs rule, creep filters chosen by held-out prediction); the
SSM itself has no input add-ons of its own. Koopman: one delay so that the lifted state sees velocity
(the paper's 10-dimensional lifting has no room for it with six channels), and a Tikhonov weight of 1
(not the class's 1e-3): the tracker derives the second tip point from the coil's measured
orientation, so the six channels are two nearly collinear triples, and the least-squares fit with
1e-3 learned large coefficients on their 1 mm difference that made LK-MPC fragile in closed loop
(diamond_70A, circle_2s, fixed controller settings: 0.625 mm at 1e-3, 0.256 / 0.291 / 0.284 mm at
0.1 / 1 / 10; with the former independent tip2 noise 0.301 and 0.302 mm at 1e-3 and 1). Open-loop
held-out prediction did not see it (0.46-0.51 mm for all four), so the value is not cross-validated;
1 is the middle of the plateau, not its best point. Constant curvature: its class defaults. Koopman
and CC keep their own input path (the dead-time search only). The same values serve every design;
nothing here is tuned per design.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

__all__ = [
    "FIT_DEFAULTS",
    "FULL_PATH",
    "INPUT_PATH_DEFAULTS",
    "InputPathChoice",
    "default_input_path",
    "fit_defaults",
    "fitting_protocol",
]

FIT_DEFAULTS: MappingProxyType[str, MappingProxyType[str, Any]] = MappingProxyType(
    {
        "ssm": MappingProxyType({"reference_encoder": "embedding"}),
        "koopman": MappingProxyType({"delays": 1, "dimension": 16, "alpha": 1.0}),
        "cc": MappingProxyType({}),
    }
)

#: The full shared input path's options (``fit_model``'s ``path_options``): the |u| features by the
#: signed-inputs rule and the creep set chosen from ``((), (0.5, 3.0))`` s by held-out prediction.
FULL_PATH: Mapping[str, Any] = MappingProxyType({"input_features": "auto", "creep_time_constants": "cv"})


class InputPathChoice(NamedTuple):
    """An input path of :func:`ssmpc.models.delay.fit_model`: ``"own"`` or ``"shared"``, and the
    shared path's options."""

    input_path: str
    path_options: Mapping[str, Any] = MappingProxyType({})


#: Model kind -> the input path ``fit_model`` takes when none is asked for: the SSM behind the full
#: shared path; every other kind its own (the dead-time search only).
INPUT_PATH_DEFAULTS: MappingProxyType[str, InputPathChoice] = MappingProxyType(
    {"ssm": InputPathChoice("shared", FULL_PATH)}
)


def fit_defaults(kind: str) -> dict[str, Any]:
    """A copy of the shared fitting hyper-parameters of model ``kind`` ({} for other kinds)."""
    return dict(FIT_DEFAULTS.get(kind, {}))


def default_input_path(kind: str) -> tuple[str, dict[str, Any]]:
    """``(input_path, path_options)`` ``fit_model`` uses for ``kind`` by default (``("own", {})`` for
    kinds :data:`INPUT_PATH_DEFAULTS` does not list)."""
    choice = INPUT_PATH_DEFAULTS.get(kind, InputPathChoice("own"))
    return choice.input_path, dict(choice.path_options)


def fitting_protocol() -> dict[str, Any]:
    """The shared fitting defaults, the default input paths and the search constants they resolve
    against, as plain JSON values: what a finished result's identity records so that results of
    former defaults are never mixed with current ones."""
    from ssmpc.models import delay, path_inputs

    return {
        "fit_defaults": {kind: dict(values) for kind, values in FIT_DEFAULTS.items()},
        "input_paths": {
            kind: [path.input_path, dict(path.path_options)] for kind, path in INPUT_PATH_DEFAULTS.items()
        },
        "search": {
            "max_input_delay": delay.MAX_INPUT_DELAY,
            "input_lag_grid": list(delay.INPUT_LAG_GRID),
            "creep_parsimony": delay.CREEP_PARSIMONY,
            "creep_grid": [list(taus) for taus in path_inputs.CREEP_GRID],
            "signed_fraction": path_inputs.SIGNED_FRACTION,
            "abs_smoothing": path_inputs.ABS_SMOOTHING,
        },
    }
