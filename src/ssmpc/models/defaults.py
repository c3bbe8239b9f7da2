"""The hyper-parameters every design's models are fitted with (reproduce, sweep, ``ssmpc fit``).

SSM: the delay-embedding encoder also maps the reference (the paper's non-delayed v_z cannot see
velocities). Koopman: one delay so that the lifted state sees velocity (the paper's
10-dimensional lifting has no room for it with six channels), and a Tikhonov weight of 1 (not the
class's 1e-3): the tracker derives the second tip point from the coil's measured orientation, so
the six channels are two nearly collinear triples, and the least-squares fit with 1e-3 learned
large coefficients on their 1 mm difference that made LK-MPC fragile in closed loop (diamond_70A,
circle_2s, fixed controller settings: 0.625 mm at 1e-3, 0.256 / 0.291 / 0.284 mm at 0.1 / 1 / 10;
with the former independent tip2 noise 0.301 and 0.302 mm at 1e-3 and 1). Open-loop held-out
prediction did not see it (0.46-0.51 mm for all four), so the value is not cross-validated; 1 is
the middle of the plateau, not its best point. Constant curvature: its class defaults. The same
values serve every design; nothing here is tuned per design.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

__all__ = ["FIT_DEFAULTS", "fit_defaults"]

FIT_DEFAULTS: MappingProxyType[str, MappingProxyType[str, Any]] = MappingProxyType(
    {
        "ssm": MappingProxyType({"reference_encoder": "embedding"}),
        "koopman": MappingProxyType({"delays": 1, "dimension": 16, "alpha": 1.0}),
        "cc": MappingProxyType({}),
    }
)


def fit_defaults(kind: str) -> dict[str, Any]:
    """A copy of the shared fitting hyper-parameters of model ``kind`` ({} for other kinds)."""
    return dict(FIT_DEFAULTS.get(kind, {}))
