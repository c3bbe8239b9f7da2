"""MuJoCo model (MJCF) of a soft notched manipulator, generated from a :class:`Design`.

Model
-----
* The body is a chain of rigid links, one per notch. The compliance of each notch is lumped into
  a joint at the notch's centre, ``x_i = (i + 1/2) * pitch`` (joints at segment mid-points match
  a Cosserat rod within a few per cent). Each joint has two bending hinges (``bend_y_i``: tip
  motion along y; ``bend_z_i``: along z, axes turned by ``principal_axis_deg`` about x, which
  couples the two cable planes) and one twist hinge (``twist_i``).
* Joint stiffness ``k = factor * E * I / pitch`` (``G J`` for twist); damping is proportional,
  ``c = time_constant * k``. A small armature keeps the local link modes well below the
  integrator's stability limit (it changes the first mode by ~1 %).
* Four spatial tendons ``cable_y_pos, cable_y_neg, cable_z_pos, cable_z_neg`` run through sites
  in the middle of each link (never on a joint plane) at 90 deg on ``cable_radius_mm``, with a
  slight helix (``cable_helix_deg``) that makes asymmetric actuation twist the body. Cable
  friction in the channels is applied by the plant in Python (a MuJoCo tendon ``frictionloss``
  would add a constraint row per cable and cost ~30 % of the step time). Motors on the tendons have
  ``forcerange >= 0``: a cable pulls or goes slack, it never pushes.
* A rigid top cap (body ``top_cap``) carries the payload (fibre, ball lens, Aurora coil) with
  its centre of mass offset from the axis; site ``fibre_tip`` is on the fibre axis at the tip,
  its local +x axis along the fibre (+x at rest); site ``aurora`` is the sensor coil.
* A mocap body ``tissue`` with a thin box geom (group 3) stands ``tissue.standoff_mm`` in front
  of the tip along +x (hook for ``ssmpc.testbed.tissue`` / ``laser``).
* Units are SI inside MuJoCo (m, kg, s, N); the plant reports mm.
* For speed the plant integrates :func:`build_physics_model` (the same model without the cables)
  and applies the cable forces ``-J^T T`` itself, with ``J`` from :class:`CableJacobian`
  (equal to the full model's tendon Jacobian to rounding, ~2.5x cheaper to evaluate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ssmpc.testbed.design import Design

__all__ = [
    "CABLE_NAMES",
    "CableJacobian",
    "ModelInfo",
    "build_mjcf",
    "build_model",
    "build_physics_model",
    "joint_stiffness",
]

CABLE_NAMES = ("cable_y_pos", "cable_y_neg", "cable_z_pos", "cable_z_neg")
_CABLE_ANGLES = (0.0, 180.0, 90.0, 270.0)  # deg about +x, measured from +y towards +z


@dataclass(frozen=True)
class ModelInfo:
    """Indices into a generated model the plant needs."""

    bend_dofs: np.ndarray  # (2 * notches,) dof addresses of the bending hinges
    twist_dofs: np.ndarray
    bend_stiffness: np.ndarray  # (2 * notches,) N m / rad
    closing_angle: float  # rad
    fibre_site: int
    aurora_site: int
    actuators: np.ndarray  # (4,) in CABLE_NAMES order
    tendons: np.ndarray
    tissue_mocap: int


def _section_inertia(design: Design) -> tuple[float, float]:
    """Second moment of area I and polar moment J of the tube section (m^4)."""
    outer = design.geometry.outer_diameter_mm * 1e-3
    inner = design.geometry.lumen_diameter_mm * 1e-3
    second = math.pi / 64.0 * (outer**4 - inner**4)
    return second, 2.0 * second


def joint_stiffness(design: Design) -> dict[str, float]:
    """Per-joint stiffness (N m / rad) of the y-bending, z-bending and twist hinges."""
    modulus = design.material.modulus_mpa * 1e6
    shear = modulus / (2.0 * (1.0 + design.material.poisson_ratio))
    second, polar = _section_inertia(design)
    pitch = design.notch_pitch_mm * 1e-3
    s = design.stiffness
    return {
        "bend_y": s.factor_y * modulus * second / pitch,
        "bend_z": s.factor_z * modulus * second / pitch,
        "twist": s.twist_factor * shear * polar / pitch,
    }


def _f(*values: float) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _exact(*values: float) -> str:
    return " ".join(f"{v:.17g}" for v in values)


def build_mjcf(design: Design, gravity: tuple[float, float, float] | None = None, cables: bool = True) -> str:
    """The MJCF XML text of ``design`` (``gravity`` overrides the design's mounting).

    ``cables=False`` leaves out the cables (via sites, spatial tendons, motors): the plant
    integrates this lighter model and applies the cable forces itself (see
    :mod:`ssmpc.testbed.plant`); bodies, joints, geoms and their indices are the same in both
    models, the remaining sites keep their names.
    """
    g = design.geometry
    n = g.notch_count
    pitch = design.notch_pitch_mm * 1e-3
    length = g.bending_length_mm * 1e-3
    r_out = g.outer_diameter_mm * 5e-4
    r_cable = g.cable_radius_mm * 1e-3
    cap_len = g.cap_length_mm * 1e-3
    dt = design.simulation.timestep_s
    stiff = joint_stiffness(design)
    damp = design.damping
    # Armature: local link modes at most 0.4 / dt rad/s (stable and damped under implicitfast).
    arm = {k: v * (dt / 0.4) ** 2 for k, v in stiff.items()}
    tau = {
        "bend_y": damp.bending_time_constant_s,
        "bend_z": damp.bending_time_constant_s,
        "twist": damp.twist_time_constant_s,
    }
    phi = math.radians(g.principal_axis_deg)
    axes = {
        "bend_y": (0.0, -math.sin(phi), math.cos(phi)),  # rotation about ~z: tip moves along +y
        "bend_z": (0.0, -math.cos(phi), -math.sin(phi)),  # rotation about ~-y: tip moves along +z
        "twist": (1.0, 0.0, 0.0),
    }
    gravity = tuple(design.mounting.gravity_m_s2 if gravity is None else gravity)
    rho = design.material.density_kg_m3
    # The lumen is hollow: scale the solid cylinder's density to the tube's mass.
    inner = g.lumen_diameter_mm * 5e-4
    rho_geom = rho * (1.0 - (inner / r_out) ** 2)

    def cable_site(name: str, body_x: float, local_x: float, cable: int) -> str:
        angle = math.radians(
            _CABLE_ANGLES[cable] + g.cable_helix_deg * min(max(body_x + local_x, 0), length) / length
        )
        return (
            f'<site name="{name}" pos="{_f(local_x, r_cable * math.cos(angle), r_cable * math.sin(angle))}" '
            f'size="0.0006" group="4" rgba="0.9 0.2 0.2 1"/>'
        )

    lines = [
        f'<mujoco model="ssmpc_{design.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{dt:.9g}" integrator="{design.simulation.integrator}" '
        f'gravity="{_f(*gravity)}">',
        '    <flag contact="disable"/>',
        "  </option>",
        '  <visual><global offwidth="800" offheight="600"/></visual>',
        "  <default>",
        '    <geom contype="0" conaffinity="0"/>',
        "  </default>",
        "  <asset>",
        '    <material name="body" rgba="0.85 0.85 0.8 1"/>',
        '    <material name="cap" rgba="0.25 0.3 0.35 1"/>',
        '    <material name="tissue" rgba="0.8 0.45 0.45 1"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light name="key" pos="0.05 -0.2 0.3" dir="0 0.5 -1" directional="true"/>',
        '    <camera name="side" pos="0.07 -0.32 0.02" xyaxes="1 0 0 0 0.06 1"/>',
        # Base: the end cap clamp and the first half-segment (rigid).
        '    <body name="base" pos="0 0 0">',
        f'      <geom name="end_cap" type="cylinder" fromto="-0.012 0 0 0 0 0" size="{r_out * 1.15:.9g}" '
        'material="cap" mass="0.01"/>',
        f'      <geom name="base_segment" type="cylinder" fromto="0 0 0 {pitch / 2:.9g} 0 0" '
        f'size="{r_out:.9g}" '
        f'material="body" density="{rho_geom:.9g}"/>',
    ]
    for c, cable in enumerate(CABLE_NAMES if cables else ()):
        lines.append("      " + cable_site(f"{cable}_s0", 0.0, -0.004, c))
    indent = "      "
    for i in range(n):
        x_joint = (i + 0.5) * pitch
        seg = pitch if i < n - 1 else length - x_joint
        lines.append(f'{indent}<body name="link_{i}" pos="{(pitch / 2 if i == 0 else pitch):.9g} 0 0">')
        for kind in ("bend_y", "bend_z", "twist"):
            lines.append(
                f'{indent}  <joint name="{kind}_{i}" type="hinge" axis="{_f(*axes[kind])}" '
                f'stiffness="{stiff[kind]:.9g}" damping="{tau[kind] * stiff[kind]:.9g}" '
                f'armature="{arm[kind]:.9g}"/>'
            )
        lines.append(
            f'{indent}  <geom name="segment_{i}" type="cylinder" fromto="0 0 0 {seg:.9g} 0 0" '
            f'size="{r_out:.9g}" '
            f'material="body" density="{rho_geom:.9g}"/>'
        )
        for c, cable in enumerate(CABLE_NAMES if cables else ()):
            lines.append(f"{indent}  " + cable_site(f"{cable}_s{i + 1}", x_joint, seg / 2, c))
        indent += "  "
    # Top cap with payload, fibre tip, sensor (child of the last link, no joint: rigid).
    seg_last = length - (n - 0.5) * pitch
    m = design.payload.mass_g * 1e-3
    r_cap = g.cap_diameter_mm * 5e-4
    oy, oz = (v * 1e-3 for v in design.payload.com_offset_mm)
    ixx = 0.5 * max(m, 1e-6) * r_cap**2
    iyy = max(m, 1e-6) * (3 * r_cap**2 + cap_len**2) / 12
    lines += [
        f'{indent}<body name="top_cap" pos="{seg_last:.9g} 0 0">',
        f'{indent}  <inertial pos="{_f(cap_len / 2, oy, oz)}" mass="{max(m, 1e-6):.9g}" '
        f'diaginertia="{_f(ixx, iyy, iyy)}"/>',
        f'{indent}  <geom name="cap" type="cylinder" fromto="0 0 0 {cap_len:.9g} 0 0" size="{r_cap:.9g}" '
        'material="cap" mass="0"/>',
        f'{indent}  <geom name="fibre" type="cylinder" fromto="{cap_len:.9g} 0 0 {cap_len + 0.0015:.9g} 0 0" '
        'size="0.0005" rgba="0.9 0.9 0.2 1" mass="0"/>',
        f'{indent}  <site name="fibre_tip" pos="{cap_len:.9g} 0 0" size="0.0008" rgba="1 0 0 1"/>',
        f'{indent}  <site name="aurora" pos="{cap_len - g.feature_spacing_mm * 5e-4:.9g} 0 0" '
        'size="0.0006"/>',
    ]
    for c, cable in enumerate(CABLE_NAMES if cables else ()):
        lines.append(f"{indent}  " + cable_site(f"{cable}_s{n + 1}", length, cap_len / 2, c))
    lines.append(f"{indent}</body>")
    for _ in range(n + 1):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    t = design.tissue
    tip_x = length + cap_len
    size = [v * 5e-4 for v in t.size_mm]
    lines += [
        f'    <body name="tissue" mocap="true" pos="{tip_x + t.standoff_mm * 1e-3 + size[0]:.9g} 0 0">',
        f'      <geom name="tissue" type="box" size="{_f(*size)}" group="3" material="tissue"/>',
        '      <site name="tumour" pos="0 0 0" size="0.001" rgba="0.2 0.2 0.9 1"/>',
        "    </body>",
        "  </worldbody>",
    ]
    if not cables:
        return "\n".join([*lines, "</mujoco>", ""])
    lines.append("  <tendon>")
    for cable in CABLE_NAMES:
        lines.append(f'    <spatial name="{cable}" width="0.0004" rgba="0.2 0.4 0.9 1">')
        lines += [f'      <site site="{cable}_s{k}"/>' for k in range(n + 2)]
        lines.append("    </spatial>")
    lines += ["  </tendon>", "  <actuator>"]
    top = 10.0 * design.actuation.max_tension_n
    for cable in CABLE_NAMES:
        lines.append(
            f'    <motor name="{cable}" tendon="{cable}" gear="-1" ctrlrange="0 {top:.9g}" '
            f'forcerange="0 {top:.9g}"/>'
        )
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


def build_model(
    design: Design, gravity: tuple[float, float, float] | None = None
) -> tuple[mujoco.MjModel, ModelInfo]:
    """Compile the MJCF of ``design``; returns the model and the indices the plant uses."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(design, gravity))
    n = design.geometry.notch_count
    stiff = joint_stiffness(design)

    def dof(name: str) -> int:
        return int(model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)])

    bend = np.array([dof(f"{k}_{i}") for i in range(n) for k in ("bend_y", "bend_z")])
    bend_k = np.array([stiff[k] for _ in range(n) for k in ("bend_y", "bend_z")])
    info = ModelInfo(
        bend_dofs=bend,
        twist_dofs=np.array([dof(f"twist_{i}") for i in range(n)]),
        bend_stiffness=bend_k,
        closing_angle=math.radians(design.stiffness.closing_angle_deg),
        fibre_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip"),
        aurora_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "aurora"),
        actuators=np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, c) for c in CABLE_NAMES]),
        tendons=np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, c) for c in CABLE_NAMES]),
        tissue_mocap=int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tissue")]),
    )
    return model, info


def _compile_aside(xml: str) -> mujoco.MjModel:
    """Compile MJCF text through ``MjSpec``, leaving MuJoCo's "last loaded XML" (which
    ``mj_saveLastXML`` writes back into, e.g. for rendering) to the full model."""
    return mujoco.MjSpec.from_string(xml).compile()


def build_physics_model(design: Design, gravity: tuple[float, float, float] | None = None) -> mujoco.MjModel:
    """The cable-free model the plant integrates (``build_mjcf(..., cables=False)``, compiled aside).

    Without actuators and tendons the only velocity derivative ``implicitfast`` treats implicitly
    is the diagonal joint damping, which is what ``Euler`` (with its default ``eulerdamp``) does:
    the two give bit-identical steps here (tested), and ``Euler`` skips the derivative pass
    (~4 % of a step). The design's other integrators are kept.
    """
    model = _compile_aside(build_mjcf(design, gravity, cables=False))
    if model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST and model.nu == model.ntendon == 0:
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    return model


class _UnsupportedTendonLayout(Exception):
    """The fast per-segment cable Jacobian cannot represent this tendon layout (use mj_tendon)."""


class CableJacobian:
    """Jacobian ``dL/dq`` (4, nv) of the cable lengths of a full model, cheaply.

    A cable segment between via sites in a link and in its jointed child depends only on that
    child's joints; ancestors move both sites together and drop out. MuJoCo's ``mj_tendon`` on
    the full chain still walks every ancestor of every segment (~half of a physics step here),
    so the Jacobian is evaluated on a light model holding each jointed segment once: one
    world-fixed parent frame per joint group, its child body with copies of the joints and the
    two sites, one two-site spatial tendon per cable and joint group (``mj_tendon`` ~4x, the
    whole evaluation with kinematics ~2.5x cheaper than ``mj_tendon`` on the full model). Segments
    within one body or into a rigid child have constant length and no Jacobian. Tendons of any
    other layout (wrapping geoms, sites skipping a jointed body) fall back to ``mj_tendon`` on a
    copy of the full model's data.

    ``jacobian(qpos)`` returns the (len(tendons), nv) Jacobian at ``qpos`` (an internal array,
    overwritten by the next call: copy it to keep it). The segment Jacobian equals the full
    model's ``ten_J`` to rounding (~1e-17 m/rad).
    """

    def __init__(self, model: mujoco.MjModel, tendons: np.ndarray) -> None:
        self.full_model = model
        self.tendons = np.asarray(tendons, dtype=int)
        self.matrix = np.zeros((len(self.tendons), model.nv))
        try:
            xml, self._qpos_index, self._segment_rows, self._segment_dofs = self._segment_mjcf(model)
        except _UnsupportedTendonLayout:
            self.model = model
            self._data = mujoco.MjData(model)
            self._segments = False
            rows, cols, entries = [], [], []
            for row, tendon in enumerate(self.tendons):
                start, count = model.ten_J_rowadr[tendon], model.ten_J_rownnz[tendon]
                rows += [row] * count
                cols += list(model.ten_J_colind[start : start + count])
                entries += list(range(start, start + count))
            self._index = (np.array(rows, dtype=int), np.array(cols, dtype=int))
            self._entries = np.array(entries, dtype=int)
            self._view = False
            return
        self.model = _compile_aside(xml)
        self._data = mujoco.MjData(self.model)
        self._segments = True
        rows, cols, entries = [], [], []
        for tendon, row in enumerate(self._segment_rows):
            start, count = self.model.ten_J_rowadr[tendon], self.model.ten_J_rownnz[tendon]
            for entry in range(start, start + count):
                rows.append(row)
                cols.append(self._segment_dofs[self.model.ten_J_colind[entry]])
                entries.append(entry)
        if len(set(zip(rows, cols, strict=True))) != len(rows):
            raise RuntimeError("a cable crosses the same joint twice; cannot build its segment model")
        self._index = (np.array(rows, dtype=int), np.array(cols, dtype=int))
        self._entries = np.array(entries, dtype=int)
        self._identity = np.array_equal(self._qpos_index, np.arange(model.nq))
        # Every cable crossing every joint in order (the usual case): ten_J *is* the dense
        # Jacobian, row by row, and ``matrix`` is a view of it (no copy per call).
        flat = np.ravel_multi_index(self._index, self.matrix.shape)
        self._view = bool(np.array_equal(flat, np.arange(self.matrix.size))) and np.array_equal(
            self._entries, np.arange(self.matrix.size)
        )
        if self._view:
            self.matrix = self._data.ten_J.reshape(self.matrix.shape)

    def _segment_mjcf(self, model: mujoco.MjModel) -> tuple[str, np.ndarray, list[int], np.ndarray]:
        kinds = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
        segments: dict[int, list[tuple[int, int, int]]] = {}  # child body -> [(row, parent site, child site)]
        for row, tendon in enumerate(self.tendons):
            if int(model.tendon_type[tendon]) != int(mujoco.mjtTendon.mjTENDON_SPATIAL):
                raise _UnsupportedTendonLayout
            adr, num = model.tendon_adr[tendon], model.tendon_num[tendon]
            if np.any(model.wrap_type[adr : adr + num] != int(mujoco.mjtWrap.mjWRAP_SITE)):
                raise _UnsupportedTendonLayout
            sites = model.wrap_objid[adr : adr + num]
            for a, b in zip(sites[:-1], sites[1:], strict=True):
                body_a, body_b = model.site_bodyid[a], model.site_bodyid[b]
                if body_a == body_b or (
                    model.body_parentid[body_b] == body_a and model.body_jntnum[body_b] == 0
                ):
                    continue  # rigidly connected: constant length
                if (
                    model.body_parentid[body_b] != body_a
                    or model.body_dofnum[body_b] != model.body_jntnum[body_b]
                ):
                    # skips a body, runs backwards, or crosses a ball/free joint
                    raise _UnsupportedTendonLayout
                joints = range(
                    model.body_jntadr[body_b], model.body_jntadr[body_b] + model.body_jntnum[body_b]
                )
                if any(int(model.jnt_type[j]) not in kinds for j in joints):
                    raise _UnsupportedTendonLayout
                segments.setdefault(int(body_b), []).append((row, int(a), int(b)))
        lines = ['<mujoco model="cable_segments">', '  <compiler angle="radian"/>', "  <worldbody>"]
        qpos_index, dofs, tendon_rows, tendon_lines = [], [], [], []
        for body in sorted(segments):
            lines.append(
                f'    <body pos="{_exact(*model.body_pos[body])}" quat="{_exact(*model.body_quat[body])}">'
            )
            lines.append('      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>')
            for joint in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
                adr = model.jnt_qposadr[joint]
                kind, pos, axis = (
                    kinds[int(model.jnt_type[joint])],
                    model.jnt_pos[joint],
                    model.jnt_axis[joint],
                )
                lines.append(
                    f'      <joint type="{kind}" pos="{_exact(*pos)}" axis="{_exact(*axis)}" '
                    f'ref="{model.qpos0[adr]:.17g}"/>'
                )
                qpos_index.append(adr)
                dofs.append(model.jnt_dofadr[joint])
            for row, _, b in segments[body]:
                lines.append(f'      <site name="b{row}_{body}" pos="{_exact(*model.site_pos[b])}"/>')
                tendon_lines.append((row, body))
            lines.append("    </body>")
            # The parent's sites sit in the world: the parent frame is the world frame here.
            lines += [
                f'    <site name="a{row}_{body}" pos="{_exact(*model.site_pos[a])}"/>'
                for row, a, _ in segments[body]
            ]
        if not segments:
            raise _UnsupportedTendonLayout
        # Tendons ordered by cable, then along the cable: ten_J is then the dense Jacobian row by row.
        lines += ["  </worldbody>", "  <tendon>"]
        for row, body in sorted(tendon_lines):
            lines.append(f'    <spatial><site site="a{row}_{body}"/><site site="b{row}_{body}"/></spatial>')
            tendon_rows.append(row)
        lines += ["  </tendon>", "</mujoco>", ""]
        return "\n".join(lines), np.array(qpos_index, dtype=int), tendon_rows, np.array(dofs, dtype=int)

    def jacobian(self, qpos: np.ndarray, qvel: np.ndarray | None = None, lead: float = 0.0) -> np.ndarray:
        """The (len(tendons), nv) Jacobian of the cable lengths at ``qpos`` (full model's layout).

        With ``qvel``, at the configuration ``lead`` seconds ahead, ``qpos + lead * qvel`` (the
        jointed segments have hinge or slide joints only, whose positions integrate linearly).
        """
        data = self._data
        if qvel is not None and lead != 0.0:
            if not self._segments:
                data.qpos[:] = qpos
                mujoco.mj_integratePos(self.model, data.qpos, qvel, lead)
            elif self._identity:
                np.multiply(qvel, lead, out=data.qpos)
                data.qpos += qpos
            else:
                data.qpos[:] = qpos[self._qpos_index] + lead * qvel[self._segment_dofs]
        elif not self._segments:
            data.qpos[:] = qpos
        elif self._identity:
            data.qpos[:] = qpos
        else:
            data.qpos[:] = qpos[self._qpos_index]
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        mujoco.mj_tendon(self.model, data)
        if not self._view:
            self.matrix[self._index] = data.ten_J[self._entries]
        return self.matrix
