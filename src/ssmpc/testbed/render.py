"""Pictures of the testbed: offscreen MuJoCo rendering, with a matplotlib fallback drawing.

:func:`render_png` tries, in order: ``mujoco.Renderer`` in this process (only when
``MUJOCO_GL`` is ``egl``/``osmesa`` or a display exists: GLFW without a display can abort),
a subprocess with ``MUJOCO_GL=egl``, one with ``MUJOCO_GL=osmesa``, and finally a matplotlib
side/top drawing of the link chain, the tissue and the laser ray. The laser ray is the fibre
axis from site ``fibre_tip`` to its hit on the tissue (geom group 3).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ssmpc.datasets import atomic_path

__all__ = ["laser_hit", "render_image", "render_png", "draw_matplotlib"]

_TISSUE_GROUP = 3
_IN_PROCESS_OK: bool | None = None


def laser_hit(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray | None:
    """World point (m) where the fibre axis hits a group-3 (tissue) geom, or None."""
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip")
    mujoco.mj_kinematics(model, data)  # mocap bodies may have moved
    origin = data.site_xpos[site].copy()
    direction = data.site_xmat[site].reshape(3, 3)[:, 0].copy()
    groups = np.zeros(6, dtype=np.uint8)
    groups[_TISSUE_GROUP] = 1
    geom = np.array([-1], dtype=np.int32)
    distance = mujoco.mj_ray(model, data, origin, direction, groups, 1, -1, geom)
    if geom[0] < 0 or distance < 0:
        return None
    return origin + distance * direction


def _camera() -> mujoco.MjvCamera:
    camera = mujoco.MjvCamera()
    camera.lookat[:] = (0.065, 0.0, -0.015)
    camera.distance = 0.28
    camera.azimuth = 120.0
    camera.elevation = -18.0
    return camera


def render_image(
    model: mujoco.MjModel, data: mujoco.MjData, width: int = 640, height: int = 480
) -> np.ndarray:
    """(height, width, 3) uint8 image from MuJoCo's offscreen renderer (raises if no GL)."""
    hit = laser_hit(model, data)
    options = mujoco.MjvOption()
    options.geomgroup[:] = 1
    options.sitegroup[:] = 0
    options.sitegroup[0] = 1
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera=_camera(), scene_option=options)
        if hit is not None:
            scene = renderer.scene
            site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip")
            for kind, size, rgba, a, b in (
                (mujoco.mjtGeom.mjGEOM_CAPSULE, 0.0004, (0.1, 1.0, 0.1, 0.9), data.site_xpos[site], hit),
                (mujoco.mjtGeom.mjGEOM_SPHERE, 0.0015, (0.1, 1.0, 0.1, 1.0), hit, hit),
            ):
                if scene.ngeom >= scene.maxgeom:
                    break
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(
                    geom,
                    kind,
                    np.array([size, size, size]),
                    np.zeros(3),
                    np.eye(3).ravel(),
                    np.array(rgba, dtype=np.float32),
                )
                if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    mujoco.mjv_connector(geom, kind, size, np.asarray(a, float), np.asarray(b, float))
                else:
                    geom.pos[:] = hit
                scene.ngeom += 1
        return renderer.render().copy()


def draw_matplotlib(model: mujoco.MjModel, data: mujoco.MjData, ax: Any = None) -> tuple[Any, Any]:
    """Side (x-z) and top (x-y) drawing of the manipulator, tissue and laser ray; returns (fig, axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if ax is None:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    else:
        axes = np.atleast_1d(ax)
        fig = axes[0].figure
    mujoco.mj_kinematics(model, data)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)]
    chain = [b for b, n in enumerate(names) if n == "base" or n.startswith("link_") or n == "top_cap"]
    tip = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip")]
    points = np.vstack([data.xpos[chain], tip]) * 1e3
    tissue = data.xpos[names.index("tissue")] * 1e3
    hit = laser_hit(model, data)
    for axis, (j, label) in zip(axes, ((2, "z"), (1, "y")), strict=False):
        axis.plot(points[:, 0], points[:, j], "-o", color="0.4", lw=6, ms=3, solid_capstyle="round")
        axis.axvline(tissue[0], color="tab:red", alpha=0.4, lw=4, label="tissue")
        if hit is not None:
            axis.plot(
                [tip[0] * 1e3, hit[0] * 1e3], [tip[j] * 1e3, hit[j] * 1e3], color="tab:green", label="laser"
            )
            axis.plot(hit[0] * 1e3, hit[j] * 1e3, "o", color="tab:green")
        axis.set(xlabel="x (mm)", ylabel=f"{label} (mm)", aspect="equal", title=f"x-{label} view")
    axes[0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    return fig, axes


def _render_subprocess(
    model: mujoco.MjModel, data: mujoco.MjData, path: Path, backend: str, width: int, height: int
) -> bool:
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "model.xml"
        mujoco.mj_saveLastXML(str(xml), model)
        state = Path(tmp) / "state.npz"
        np.savez(state, qpos=data.qpos, mocap_pos=data.mocap_pos, mocap_quat=data.mocap_quat)
        code = (
            "import sys, numpy as np, mujoco, matplotlib\n"
            "matplotlib.use('Agg')\n"
            "import matplotlib.pyplot as plt\n"
            "from ssmpc.testbed.render import render_image\n"
            "m = mujoco.MjModel.from_xml_path(sys.argv[1]); d = mujoco.MjData(m)\n"
            "s = np.load(sys.argv[2], allow_pickle=False)\n"
            "d.qpos[:] = s['qpos']; d.mocap_pos[:] = s['mocap_pos']; d.mocap_quat[:] = s['mocap_quat']\n"
            "mujoco.mj_forward(m, d)\n"
            f"plt.imsave(sys.argv[3], render_image(m, d, {int(width)}, {int(height)}))\n"
        )
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        try:
            done = subprocess.run(
                [sys.executable, "-c", code, str(xml), str(state), str(path)],
                env=env,
                capture_output=True,
                timeout=120,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired):
            return False
        return done.returncode == 0 and path.exists() and path.stat().st_size > 0


def render_png(plant: Any, path: str | os.PathLike[str], width: int = 640, height: int = 480) -> Path:
    """Write a PNG of the plant's current state (MuJoCo offscreen, else a matplotlib drawing).

    ``plant`` is a :class:`~ssmpc.testbed.plant.TestbedPlant` (or anything with ``model``, ``data``).
    The method used is recorded in the returned path's sibling ``<name>.json``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(path)
    model, data = plant.model, plant.data
    method = None
    with atomic_path(target) as tmp:
        png = tmp.with_suffix(".png")
        global _IN_PROCESS_OK
        if _IN_PROCESS_OK is None:
            # GLFW without a display aborts the process on a second attempt: only try in-process
            # rendering when a headless backend was chosen or a display exists, and only once.
            _IN_PROCESS_OK = os.environ.get("MUJOCO_GL", "").lower() in ("egl", "osmesa") or bool(
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            )
        if _IN_PROCESS_OK:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    plt.imsave(png, render_image(model, data, width, height))
                method = f"mujoco ({os.environ.get('MUJOCO_GL', 'default')})"
            except Exception:  # no GL context in this process: do not try again here
                _IN_PROCESS_OK = False
        if method is None:
            for backend in ("egl", "osmesa"):
                if _render_subprocess(model, data, png, backend, width, height):
                    method = f"mujoco ({backend}, subprocess)"
                    break
        if method is None:
            fig, _ = draw_matplotlib(model, data)
            fig.savefig(png, format="png", dpi=100)
            plt.close(fig)
            method = "matplotlib fallback"
        os.replace(png, tmp)
    with atomic_path(target.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps({"image": target.name, "method": method}), encoding="utf-8")
    return target
