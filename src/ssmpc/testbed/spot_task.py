"""Tip reference for the laser-spot task: where the fibre tip must be to put the spot on the tumour.

Approximation: the fibre axis keeps a fixed direction ``a`` (default world +x). The spot then
lands on the tumour point ``T`` whenever the tip lies on the line through ``T`` along ``a``; the
reference takes the point of that line whose x is the rest tip's x, ``tip = T - s a`` with
``s = (T_x - tip_rest_x) / a_x``. For ``a = +x`` this is ``tip = (tip_rest_x, T_y, T_z)``.

For a tumour point on the tissue surface this is exact whatever the tissue translation and
rotation (the ray through the point hits it first, unless the tissue tilts so far that another
part of it is in the way). A real manipulator changes its fibre direction as it bends; the
residual spot error is then about ``distance * tan(change of direction)``, and the closed loop sees
it in the spot error (:func:`ssmpc.testbed.laser.spot_error_mm`), not in the tip tracking error.
Under gravity the simulated tip pitches down by ~20 deg at rest, so with a :class:`TissueDriver`
``fibre_axis="rest"`` (the fibre direction at rest) is much closer than +x.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS, Trajectory
from ssmpc.testbed.tissue import MM_PER_M, StewartPlatform, TissueDriver, TumourMotion, tumour_point_world

__all__ = ["TIP2_OFFSET_MM", "tip_reference", "tip_reference_from_driver"]

#: Distance (mm) of the second feature point behind the tip along the fibre axis.
TIP2_OFFSET_MM = 1.0


def _time(time: Any) -> np.ndarray:
    times = np.asarray(time, dtype=float)
    if times.ndim != 1 or times.size < 1:
        raise ValueError(f"`time` must be (samples,) with at least one sample; received shape {times.shape}")
    return times


def _point(name: str, value: Any) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"`{name}` must be 3 finite numbers; received {value!r}")
    return array


def tip_reference(
    motion: TumourMotion,
    platform: StewartPlatform,
    time: Any,
    tip_rest_mm: Any,
    tumour_point_tissue_mm: Any,
    tissue_position_mm: Any,
    tissue_quaternion: Any = (1.0, 0.0, 0.0, 0.0),
    fibre_axis: Any = (1.0, 0.0, 0.0),
    with_tip2: bool = False,
) -> Trajectory:
    """Tip reference (mm, channels tip_x/y/z) that keeps the laser spot on the moving tumour point.

    ``tip_rest_mm`` is the fibre-tip position at rest (world, mm; its x is kept), the tissue rest
    pose is ``tissue_position_mm`` / ``tissue_quaternion`` and the tumour point is fixed in the tissue
    frame. ``fibre_axis`` is the assumed constant fibre direction (world; normalised; its x
    component must be > 0.1). The platform stroke is checked over ``time`` (ValueError naming the
    leg if exceeded). ``with_tip2`` adds the second feature point 1 mm behind the tip along the
    fibre axis (channels tip2_*). See the module docstring for the approximation.
    """
    times = _time(time)
    tip_rest = _point("tip_rest_mm", tip_rest_mm)
    axis = _point("fibre_axis", fibre_axis)
    axis = axis / (np.linalg.norm(axis) or 1.0)
    if not axis[0] > 0.1:
        raise ValueError(
            f"`fibre_axis` must point along +x (x component > 0.1 after normalising); received {axis}"
        )
    displacement, quaternion = motion.pose(times)
    platform.check_trajectory(displacement, quaternion, time=times)
    tumour = tumour_point_world(motion, times, tissue_position_mm, tissue_quaternion, tumour_point_tissue_mm)
    along = (tumour[:, 0] - tip_rest[0]) / axis[0]
    tip = tumour - along[:, None] * axis
    names = TIP_CHANNELS
    if with_tip2:
        tip = np.hstack([tip, tip - TIP2_OFFSET_MM * axis])
        names = TIP_CHANNELS + TIP2_CHANNELS
    return Trajectory(
        time=times,
        measurements=tip,
        measurement_names=names,
        units={name: "mm" for name in names},
        metadata={
            "kind": "tip_reference",
            "task": "laser_spot",
            "approximation": "constant fibre axis: tip on the line through the tumour point along "
            "fibre_axis, tip x held at rest",
            "fibre_axis": axis.tolist(),
            "tumour_motion": motion.config.to_dict(),
            "seed": motion.seed,
            "platform": platform.config.to_dict(),
            "tumour_point_tissue_mm": np.asarray(tumour_point_tissue_mm, dtype=float).tolist(),
            "tissue_position_mm": np.asarray(tissue_position_mm, dtype=float).tolist(),
            "tissue_quaternion": np.asarray(tissue_quaternion, dtype=float).tolist(),
            "tip_rest_mm": tip_rest.tolist(),
        },
    )


def tip_reference_from_driver(
    driver: TissueDriver,
    time: Any,
    tip_rest_mm: Any = None,
    site: str = "fibre_tip",
    fibre_axis: Any = (1.0, 0.0, 0.0),
    with_tip2: bool = False,
) -> Trajectory:
    """:func:`tip_reference` for the tissue, motion, platform and tumour point of a :class:`TissueDriver`.

    ``tip_rest_mm=None`` reads the current position of ``site`` from ``driver.data`` (m -> mm);
    ``fibre_axis="rest"`` reads the site's current +x axis.
    """
    import mujoco

    site_id = mujoco.mj_name2id(driver.model, mujoco.mjtObj.mjOBJ_SITE, site)
    if site_id < 0 and (tip_rest_mm is None or isinstance(fibre_axis, str)):
        raise ValueError(f"`site` must name a site of the model; received {site!r}")
    if tip_rest_mm is None:
        tip_rest_mm = np.array(driver.data.site_xpos[site_id], dtype=float) * MM_PER_M
    if isinstance(fibre_axis, str):
        if fibre_axis != "rest":
            raise ValueError(f"`fibre_axis` must be 3 numbers or 'rest'; received {fibre_axis!r}")
        fibre_axis = np.array(driver.data.site_xmat[site_id], dtype=float).reshape(3, 3)[:, 0]
    return tip_reference(
        driver.motion,
        driver.platform,
        time,
        tip_rest_mm,
        driver.tumour_point_mm,
        driver.rest_position_mm,
        driver.rest_quaternion,
        fibre_axis=fibre_axis,
        with_tip2=with_tip2,
    )
