"""The laser spot as a smooth function of the two tip points and the tissue pose, with its Jacobian.

The fibre ray starts at the tip ``a`` and runs along ``e = a - b`` (``b``: the second tip point,
behind the tip on the fibre axis). The tissue's front face is a plane, fixed in the tissue frame
(point ``p0``, normal ``n0`` towards the fibre); with the tissue at world pose ``(P, R)`` it passes
through ``c = P + R p0`` with normal ``n = R n0``. The ray meets it at::

    w = a + s e,    s = n.(c - a) / n.e        (s > 0: in front of the tip)

which needs no normalised direction. With ``Pi = I - e n' / (n.e)`` (the oblique projection onto
the plane along the ray), ``dw/da = (1 + s) Pi`` and ``dw/db = -s Pi``. The spot is reported in
the plane's own 2-D coordinates ``uv = A R' (w - P)`` (``A``: two in-plane unit axes of the tissue
frame), where the tumour point of the tissue frame sits still while the tissue moves: the spot
error is ``uv - A T``, and its Jacobian is ``A R' dw``. Every surrogate that decodes the two tip
points gets the spot the same way (:func:`spot_jacobian_state`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["SpotMissError", "TissueSurface", "spot_on_surface", "spot_uv_batch", "spot_jacobian_state"]

#: |cos| of the angle between the ray and the plane below which the ray counts as grazing
GRAZING_COS = 0.05


class SpotMissError(ValueError):
    """The fibre ray does not hit the tissue face (behind the tip, grazing, or outside the face)."""


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(
            f"`{name}` must be finite with shape {shape}; received {np.asarray(value).tolist()!r}"
        )
    return array


@dataclasses.dataclass(frozen=True)
class TissueSurface:
    """The tissue's front face in the tissue frame (mm): a rectangle of the plane through ``point_mm``.

    normal : unit normal pointing at the fibre. axes : (2, 3) in-plane unit axes (u, v).
    half_extent_mm : half sizes of the face along ``axes``; a spot or tumour point outside is off the
    tissue.
    """

    point_mm: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    axes: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    half_extent_mm: tuple[float, float] = (30.0, 30.0)

    def __post_init__(self) -> None:
        point = _array("point_mm", self.point_mm, (3,))
        normal = _array("normal", self.normal, (3,))
        axes = _array("axes", self.axes, (2, 3))
        extent = _array("half_extent_mm", self.half_extent_mm, (2,))
        if abs(np.linalg.norm(normal) - 1.0) > 1e-9:
            raise ValueError(f"`normal` must be a unit vector; received {normal.tolist()}")
        if not np.allclose(axes @ axes.T, np.eye(2), atol=1e-9) or np.max(np.abs(axes @ normal)) > 1e-9:
            raise ValueError(
                "`axes` must be two orthonormal vectors perpendicular to the normal; "
                f"received {axes.tolist()}"
            )
        if np.any(extent <= 0):
            raise ValueError(f"`half_extent_mm` must be positive; received {extent.tolist()}")
        object.__setattr__(self, "point_mm", tuple(point.tolist()))
        object.__setattr__(self, "normal", tuple(normal.tolist()))
        object.__setattr__(self, "axes", tuple(tuple(row) for row in axes.tolist()))
        object.__setattr__(self, "half_extent_mm", tuple(extent.tolist()))

    @classmethod
    def from_design(cls, design: Any) -> TissueSurface:
        """The face of the testbed's tissue box (``design.tissue.size_mm``) that looks at the tip (-x)."""
        size = np.asarray(design.tissue.size_mm, dtype=float)
        return cls(point_mm=(-0.5 * size[0], 0.0, 0.0), half_extent_mm=(0.5 * size[1], 0.5 * size[2]))

    def uv(self, point_tissue_mm: Any) -> np.ndarray:
        """In-plane coordinates (2,) of a tissue-frame point; SpotMissError if off the face."""
        point = _array("tumour_point_tissue_mm", point_tissue_mm, (3,))
        offset = point - np.asarray(self.point_mm)
        height = float(offset @ np.asarray(self.normal))
        uv = np.asarray(self.axes) @ offset
        if abs(height) > 1e-3 or np.any(np.abs(uv) > np.asarray(self.half_extent_mm)):
            raise SpotMissError(
                "`tumour_point_tissue_mm` must lie on the tissue face "
                f"(within {list(self.half_extent_mm)} mm "
                f"of its centre, on the plane); received {point.tolist()} ({height:.3g} mm off the plane)"
            )
        return uv


def spot_on_surface(
    tip_mm: np.ndarray,
    tip2_mm: np.ndarray,
    tissue_position_mm: np.ndarray,
    tissue_rotation: np.ndarray,
    surface: TissueSurface,
    check: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spot ``uv`` (2,) on the face and its Jacobians (2, 3) with respect to ``tip_mm`` and ``tip2_mm``.

    ``check`` raises :class:`SpotMissError` when the ray is grazing or points away from the face,
    or the spot is off it, and ``ValueError`` on non-finite input (e.g. a NaN tissue frame);
    ``check=False`` returns the plane intersection regardless (still finite while ``n.e != 0``).
    """
    a = np.asarray(tip_mm, dtype=float)
    b = np.asarray(tip2_mm, dtype=float)
    P = np.asarray(tissue_position_mm, dtype=float)
    R = np.asarray(tissue_rotation, dtype=float)
    if check:
        for name, value, shape in (
            ("tip_mm", a, (3,)),
            ("tip2_mm", b, (3,)),
            ("tissue_position_mm", P, (3,)),
            ("tissue_rotation", R, (3, 3)),
        ):
            _array(name, value, shape)
    n = R @ np.asarray(surface.normal)
    c = P + R @ np.asarray(surface.point_mm)
    e = a - b
    ne = float(n @ e)
    norm_e = float(np.linalg.norm(e))
    if check and not (norm_e > 0 and ne < -GRAZING_COS * norm_e):
        raise SpotMissError(
            "the fibre ray misses the tissue face: cos(angle to its normal) = "
            f"{-ne / max(norm_e, 1e-300):.3g}, "
            f"expected > {GRAZING_COS} (pointing at the face)"
        )
    s = float(n @ (c - a)) / ne
    if check and s <= 0:
        raise SpotMissError(f"the tissue face is behind the fibre tip (ray parameter {s:.3g}, expected > 0)")
    w = a + s * e
    Pi = np.eye(3) - np.outer(e, n) / ne
    AR = np.asarray(surface.axes) @ R.T
    uv = AR @ (w - P - R @ np.asarray(surface.point_mm))
    if check and np.any(np.abs(uv) > np.asarray(surface.half_extent_mm)):
        raise SpotMissError(
            f"the spot {uv.round(3).tolist()} mm is off the tissue face "
            f"(half extent {list(surface.half_extent_mm)})"
        )
    J = AR @ Pi
    return uv, (1.0 + s) * J, -s * J


def spot_uv_batch(
    tip_mm: np.ndarray,
    tip2_mm: np.ndarray,
    tissue_position_mm: np.ndarray,
    tissue_rotation: np.ndarray,
    surface: TissueSurface,
) -> np.ndarray:
    """:func:`spot_on_surface`'s ``uv`` for many stages at once (stages, 2), no Jacobians, no checks.

    Inputs are (stages, 3) and rotations (stages, 3, 3). A stage whose ray is grazing or points
    away from the face (``n.e >= -GRAZING_COS |e|``) or meets it behind the tip is NaN.
    """
    a, b = np.asarray(tip_mm, float), np.asarray(tip2_mm, float)
    P, R = np.asarray(tissue_position_mm, float), np.asarray(tissue_rotation, float)
    n = R @ np.asarray(surface.normal)
    p0 = R @ np.asarray(surface.point_mm)
    e = a - b
    ne = np.einsum("ij,ij->i", n, e)
    norm_e = np.linalg.norm(e, axis=1)
    valid = ne < -GRAZING_COS * norm_e
    s = np.einsum("ij,ij->i", n, P + p0 - a) / np.where(valid, ne, -1.0)
    valid &= s > 0
    w = a + s[:, None] * e
    local = np.einsum("ikj,ik->ij", R, w - P - p0)  # R' (w - c)
    uv = local @ np.asarray(surface.axes).T
    uv[~valid] = np.nan
    return uv


def spot_jacobian_state(
    model: Any,
    x: np.ndarray,
    tissue_position_mm: np.ndarray,
    tissue_rotation: np.ndarray,
    surface: TissueSurface,
    check: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Spot ``uv`` (2,) predicted by a surrogate at state ``x`` and its Jacobian (2, n_state).

    Generic: the model's decoder gives the two tip points (channels tip_* and tip2_*), the chain
    rule through the decoder's Jacobian gives d uv / dx. No model-specific code.
    """
    from ssmpc.closed_loop.estimation import decode_jacobian
    from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS

    names = list(model.measurement_names_)
    missing = [c for c in TIP_CHANNELS + TIP2_CHANNELS if c not in names]
    if missing:
        raise ValueError(
            f"the model must decode the tip points {list(TIP_CHANNELS + TIP2_CHANNELS)}; missing {missing}"
        )
    tip = [names.index(c) for c in TIP_CHANNELS]
    tip2 = [names.index(c) for c in TIP2_CHANNELS]
    z = np.asarray(model.decode(np.asarray(x, float)), float)
    Jz = decode_jacobian(model, np.asarray(x, float))
    uv, Ja, Jb = spot_on_surface(z[tip], z[tip2], tissue_position_mm, tissue_rotation, surface, check=check)
    return uv, Ja @ Jz[tip] + Jb @ Jz[tip2]
