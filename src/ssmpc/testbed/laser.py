"""The laser spot: the ray from the fibre tip along the fibre axis, hitting the tissue.

The fibre tip is a MuJoCo site whose +x axis is the fibre axis; the tissue is a body whose geoms
are in geom group 3 (:data:`TISSUE_GEOM_GROUP`). MuJoCo works in metres; everything returned here
is in millimetres (converted at this boundary).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["LaserSpot", "TISSUE_GEOM_GROUP", "laser_spot", "spot_error_mm"]

#: Geom group of the tissue; the ray ignores every other group (the manipulator, the floor, ...).
TISSUE_GEOM_GROUP = 3
MM_PER_M = 1000.0
_NAN3 = (float("nan"),) * 3


@dataclasses.dataclass(frozen=True)
class LaserSpot:
    """Where the laser hits the tissue (all mm). On a miss ``hit`` is False and the rest is NaN.

    world_mm : (3,) spot in the world frame.
    tissue_mm : (3,) spot in the tissue body frame.
    distance_mm : distance from the fibre tip to the spot along the fibre axis.
    """

    hit: bool
    world_mm: np.ndarray
    tissue_mm: np.ndarray
    distance_mm: float

    def __post_init__(self) -> None:
        for name in ("world_mm", "tissue_mm"):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (3,):
                raise ValueError(f"`{name}` must have shape (3,); received {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "hit", bool(self.hit))
        object.__setattr__(self, "distance_mm", float(self.distance_mm))

    def to_dict(self) -> dict[str, Any]:
        return {
            "hit": self.hit,
            "world_mm": self.world_mm.tolist(),
            "tissue_mm": self.tissue_mm.tolist(),
            "distance_mm": self.distance_mm,
        }


def _object_id(model: Any, kind: Any, name: str, field: str) -> int:
    import mujoco

    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise ValueError(f"`{field}` must name a {kind.name[6:].lower()} of the model; received {name!r}")
    return int(index)


def laser_spot(
    model: Any,
    data: Any,
    site: str = "fibre_tip",
    tissue_body: str = "tissue",
    bodyexclude: int | None = None,
) -> LaserSpot:
    """Cast the fibre ray from ``site`` along the site's +x axis onto the tissue (uses ``mj_ray``).

    Only geoms in group :data:`TISSUE_GEOM_GROUP` are considered (static ones included, so a
    tissue fixed to the world works too); ``bodyexclude`` (default: the body carrying ``site``,
    pass -1 for none) is skipped.
    A hit on a group-3 geom that does not belong to ``tissue_body`` blocks the beam: ``hit=False``.
    Reads ``data.site_xpos/site_xmat/xpos/xmat`` (metres), so after moving a mocap body call
    ``mujoco.mj_kinematics`` first. Results are in mm.
    """
    import mujoco

    site_id = _object_id(model, mujoco.mjtObj.mjOBJ_SITE, site, "site")
    body_id = _object_id(model, mujoco.mjtObj.mjOBJ_BODY, tissue_body, "tissue_body")
    exclude = int(model.site_bodyid[site_id]) if bodyexclude is None else int(bodyexclude)
    origin = np.array(data.site_xpos[site_id], dtype=float)
    direction = np.array(data.site_xmat[site_id], dtype=float).reshape(3, 3)[:, 0]
    groups = np.zeros(6, dtype=np.uint8)
    groups[TISSUE_GEOM_GROUP] = 1
    geom = np.full(1, -1, dtype=np.int32)
    distance = mujoco.mj_ray(model, data, origin, direction, groups, 1, exclude, geom)
    if distance < 0 or int(model.geom_bodyid[geom[0]]) != body_id:
        return LaserSpot(False, _NAN3, _NAN3, float("nan"))
    world = origin + distance * direction
    rotation = np.array(data.xmat[body_id], dtype=float).reshape(3, 3)
    local = rotation.T @ (world - np.array(data.xpos[body_id], dtype=float))
    return LaserSpot(True, world * MM_PER_M, local * MM_PER_M, distance * MM_PER_M)


def spot_error_mm(spot: LaserSpot, tumour_point_tissue_mm: Any) -> float:
    """Distance (mm) in the tissue frame from the laser spot to the tumour point; NaN on a miss."""
    point = np.asarray(tumour_point_tissue_mm, dtype=float)
    if point.shape != (3,):
        raise ValueError(f"`tumour_point_tissue_mm` must have shape (3,); received {point.shape}")
    if not spot.hit:
        return float("nan")
    return float(np.linalg.norm(spot.tissue_mm - point))
