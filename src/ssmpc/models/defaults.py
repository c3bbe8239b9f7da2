"""The hyper-parameters every design's models are fitted with (reproduce, sweep, ``ssmpc fit``).

SSM: the delay-embedding encoder also maps the reference (the paper's non-delayed v_z cannot see
velocities). Koopman: one delay so that the lifted state sees velocity (the paper's
10-dimensional lifting has no room for it with six channels). Constant curvature: its class
defaults. The same values serve every design; nothing here is tuned per design.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

__all__ = ["FIT_DEFAULTS", "fit_defaults"]

FIT_DEFAULTS: MappingProxyType[str, MappingProxyType[str, Any]] = MappingProxyType(
    {
        "ssm": MappingProxyType({"reference_encoder": "embedding"}),
        "koopman": MappingProxyType({"delays": 1, "dimension": 16}),
        "cc": MappingProxyType({}),
    }
)


def fit_defaults(kind: str) -> dict[str, Any]:
    """A copy of the shared fitting hyper-parameters of model ``kind`` ({} for other kinds)."""
    return dict(FIT_DEFAULTS.get(kind, {}))
