"""The simulated testbed plant: MuJoCo manipulator + lead-screw actuation + Aurora tracker.

``u = controller.step(measurement, reference); measurement = plant.step(u)``: the plant takes
four cable tensions (N), holds them one tracker period and returns the tracker's measurement
(mm). The same interface fits a real robot (tension actuators + a scikit-surgerynditracker).

Nonlinearity beyond MuJoCo's large-rotation geometry is added in Python between physics steps
(every ``simulation.nonlinear_update_steps`` steps): the hardening of the notches as their gaps
close (``qfrc_applied`` on the bending hinges) and the cable friction in the channels (the
transmitted tension is lowered while a cable is pulled in and raised while it pays out,
``cable_friction_n * tanh(v / 10 mm/s)``).

Speed (one core, >= 20x real time): ``mj_tendon`` on the four 15-site cables costs about half of
a MuJoCo step, because every cable segment's Jacobian walks all of the segment's ancestors. The
plant therefore integrates a copy of the model without the cables and their motors
(:func:`~ssmpc.testbed.mjcf.build_physics_model`; same bodies and joints) and applies the
cable forces itself as the motors did, ``qfrc = -J^T T``, with the cable Jacobian ``J`` from
:class:`~ssmpc.testbed.mjcf.CableJacobian` (the jointed cable segments alone; equal to the full
model's ``ten_J`` to rounding). ``J`` is evaluated once every ``_JACOBIAN_INTERVAL`` (2) update
intervals, at their mean substep (``qpos + (2 n - 1) / 2 * dt * qvel`` for ``n`` steps per
interval: the moment arms then match per-substep ones to second order). Tensions, friction and
stiffening are updated per interval exactly as before. :attr:`TestbedPlant.model` /
:attr:`TestbedPlant.data` stay the full model (cables, motors, tendon paths for rendering,
``actuator_force``), brought to the physics state after every ``reset`` and ``step``. Tip poses
are read from the physics data after each interval as before (the kinematics of its last
substep's start). Tip trajectories agree with the one-model plant to ~1-3e-3 mm (tracker noise:
0.02 mm; ``benchmarks/check_testbed_equivalence.py``, ``tests/test_testbed_speed.py``).
"""

from __future__ import annotations

import math
import os

import mujoco
import numpy as np

from ssmpc.testbed.actuation import INPUT_NAMES, LeadScrewActuation
from ssmpc.testbed.design import Design, design_to_toml, resolve_design
from ssmpc.testbed.mjcf import CableJacobian, build_model, build_physics_model
from ssmpc.testbed.sensor import MEASUREMENT_NAMES, AuroraTracker

__all__ = ["TestbedPlant", "SimulationUnstableError", "INPUT_NAMES", "MEASUREMENT_NAMES"]

_REST_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
_FRICTION_SPEED = 1e-2  # m/s, smoothing speed of the cable friction
_JACOBIAN_INTERVAL = 2  # update intervals per cable-Jacobian evaluation (5 ms at the defaults)
#: Joint speed (rad/s, the fastest dof) above which the notch stiffening is updated every physics
#: step instead of held over an update interval. Held, the cubic stiffening of a soft, heavy design at
#: large deflection can feed an oscillation that grows until MuJoCo resets (a controller switching
#: cables bang-bang between bounds set one off on a diamond_90A population point). Full-range
#: random bang-bang tensions move the shipped designs' joints at <= 7.5 rad/s (that point's at
#: 9.2 rad/s stepped every physics step), so ordinary runs never cross it and stay bit-identical.
_SUBSTEP_SPEED = 30.0
#: MuJoCo's warnings for a non-finite or huge position, velocity or acceleration (it then resets).
_BAD_STATE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


class SimulationUnstableError(FloatingPointError):
    """MuJoCo flagged a non-finite or huge position, velocity or acceleration (and reset its state)."""


class TestbedPlant:
    """Simulated soft laser manipulator.

    Parameters
    ----------
    design : a :class:`Design`, a built-in design name or a path to a design TOML file.
    seed : seeds sensor noise, dropped frames and load-cell noise (the physics is deterministic).
    sensor_noise_mm : overrides the design's tracker noise (0 for a noise-free tracker).
    dropout_probability : overrides the design's dropped-frame probability.
    gravity : overrides the design's gravity vector (m/s^2), e.g. ``(0, 0, 0)``.

    Attributes
    ----------
    measurement_names, input_names : channel names (mm, world frame) and cable tensions (N).
    input_lower, input_upper : (4,) pretension floor and maximum tension of the design.
    sample_period : tracker period (s); ``step`` holds a command this long.
    time : simulated time since ``reset`` (s).
    applied_tensions : load-cell reading (N, with noise) of the tension applied in the last step.
    model, data : the MuJoCo model and data (for the laser, the tissue and rendering), in step
        with the physics after every ``reset`` and ``step`` (the physics itself runs on a
        cable-free copy: edit the design, not ``model``, to change the physics). ``qpos``,
        ``qvel``, ``ctrl``, ``qfrc_applied`` and the kinematics are updated at once; tendon
        paths, ``actuator_force`` and the velocity stage when ``data`` is next read.
    tracker : the simulated Aurora (:class:`~ssmpc.testbed.sensor.AuroraTracker`, ``get_frame()``).
    actuation : the lead-screw tension loop (:class:`~ssmpc.testbed.actuation.LeadScrewActuation`).
    tissue_home_mm : nominal centre of the tissue box, ``tissue.standoff_mm`` in front of the
        resting tip along +x (the mocap body ``tissue`` is put there on ``reset``).
    """

    __test__ = False  # not a pytest test class
    measurement_names: tuple[str, ...] = MEASUREMENT_NAMES
    input_names: tuple[str, ...] = INPUT_NAMES

    def __init__(
        self,
        design: Design | str | os.PathLike[str],
        seed: int = 0,
        sensor_noise_mm: float | None = None,
        dropout_probability: float | None = None,
        gravity: tuple[float, float, float] | None = None,
    ) -> None:
        self.design = resolve_design(design)
        if dropout_probability is not None:
            self.design = self.design.replace(sensor={"dropout_probability": float(dropout_probability)})
        self.gravity = tuple(self.design.mounting.gravity_m_s2 if gravity is None else gravity)
        if len(self.gravity) != 3 or not all(np.isfinite(self.gravity)):
            raise ValueError(f"`gravity` must be 3 finite numbers (m/s^2); received {gravity!r}")
        self.model, self._info = build_model(self.design, self.gravity)
        self._data = mujoco.MjData(self.model)
        self._view_stale = False
        # The physics runs on the same model without the cables (see the module notes).
        self._physics_model = build_physics_model(self.design, self.gravity)
        self._physics = mujoco.MjData(self._physics_model)
        # Views of the physics state (MjData's buffers live as long as the data).
        self._qpos, self._qvel = self._physics.qpos, self._physics.qvel
        self._qfrc_applied = self._physics.qfrc_applied
        if (self._physics_model.nv, self._physics_model.nbody) != (self.model.nv, self.model.nbody):
            raise RuntimeError("the cable-free physics model does not match the full model")
        self._physics_fibre_site = mujoco.mj_name2id(
            self._physics_model, mujoco.mjtObj.mjOBJ_SITE, "fibre_tip"
        )
        self._tip_body = int(self._physics_model.site_bodyid[self._physics_fibre_site])
        self._tip_xpos = self._physics.site_xpos[self._physics_fibre_site]  # views, (3,) and (9,)
        self._tip_xmat = self._physics.site_xmat[self._physics_fibre_site]
        self._cables = CableJacobian(self.model, self._info.tendons)
        self._jacobian = self._cables.matrix
        self._friction_jacobian = np.zeros_like(self._jacobian)
        self._jacobian_age = 0
        self._max_force = self.model.actuator_forcerange[self._info.actuators, 1].copy()
        self._tension = np.zeros(4)
        self._speed = np.zeros(4)
        self._qfrc = np.zeros(self.model.nv)
        act = self.design.actuation
        self.input_lower = np.full(4, act.pretension_n)
        self.input_upper = np.full(4, act.max_tension_n)
        self.sample_period = 1.0 / self.design.sensor.rate_hz
        sim = self.design.simulation
        self._chunk = sim.nonlinear_update_steps
        self._chunk_duration = self._chunk * sim.timestep_s
        self._steps_per_sample = max(1, round(self.sample_period / sim.timestep_s))
        self._chunks_per_sample = max(1, round(self._steps_per_sample / self._chunk))
        # The cable Jacobian is refreshed every _JACOBIAN_INTERVAL update intervals, evaluated at
        # their mean substep (see the module notes).
        self._lead = 0.5 * (_JACOBIAN_INTERVAL * self._chunk - 1) * sim.timestep_s
        self._friction = self.design.damping.cable_friction_n
        # The motors clamp to [0, top]; skip a clamp that cannot bind (tension in [pretension, max]
        # +- friction).
        self._clamp_low = self._friction > act.pretension_n
        self._clamp_high = act.max_tension_n + self._friction > self._max_force.min()
        self._sensor_noise_mm = sensor_noise_mm
        self._bend_qpos = np.array(
            [self.model.jnt_qposadr[self.model.dof_jntid[d]] for d in self._info.bend_dofs]
        )
        # Notch closing, -gain k theta |theta / closing|^(p - 1), as c * theta |theta|^(p - 1) over
        # all dofs (c = 0 off the bending hinges) when qpos and dofs share addresses (hinges only).
        stiff = self.design.stiffness
        self._stiffening_power = stiff.stiffening_exponent - 1
        coef = (
            -stiff.stiffening_gain
            * self._info.bend_stiffness
            / self._info.closing_angle**self._stiffening_power
        )
        self._stiffening_all_dofs = self.model.nq == self.model.nv and np.array_equal(
            self._bend_qpos, self._info.bend_dofs
        )
        self._stiffening_coef = np.zeros(self.model.nv)
        self._stiffening_coef[self._info.bend_dofs] = coef
        if not self._stiffening_all_dofs:
            self._stiffening_coef = coef
        self._stiffening = np.zeros(self.model.nv)  # generalised force, all dofs
        self.seed = seed
        self.time = 0.0
        self.reset(seed)

    # ---------------------------------------------------------------- state
    def _rngs(self, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise TypeError(f"`seed` must be an integer; received {seed!r}")
        sensor, load = np.random.SeedSequence(int(seed)).spawn(2)
        return np.random.default_rng(sensor), np.random.default_rng(load)

    def _check_stable(self, when: str) -> None:
        """Raise :class:`SimulationUnstableError` if MuJoCo flagged a bad state (it has then reset
        its state: stop rather than go on from the reset pose)."""
        if any(self._physics.warning[w].number for w in _BAD_STATE_WARNINGS):
            sim = self.design.simulation
            raise SimulationUnstableError(
                f"the testbed simulation went unstable {when} (design {self.design.name!r}; "
                f"`simulation.timestep_s` = {sim.timestep_s}, `nonlinear_update_steps` = "
                f"{sim.nonlinear_update_steps}); call reset() before stepping again"
            )

    def _rest_state(self) -> tuple[np.ndarray, np.ndarray]:
        key = (design_to_toml(self.design), self.gravity)
        if key not in _REST_CACHE:
            data = self._physics
            mujoco.mj_resetData(self._physics_model, data)
            self._jacobian_age = 0
            damping = self._physics_model.dof_damping.copy()
            self._set_damping(damping * 20.0)  # settle fast, then release
            for _ in range(int(1.0 / (self._chunk * self.model.opt.timestep))):
                self._physics_chunk(self.input_lower, advance_actuators=False)
            self._set_damping(damping)
            for _ in range(int(1.5 / (self._chunk * self.model.opt.timestep))):
                self._physics_chunk(self.input_lower, advance_actuators=False)
            self._check_stable("while settling to its rest pose under pretension")
            _REST_CACHE[key] = (data.qpos.copy(), data.qvel.copy())
        qpos, qvel = _REST_CACHE[key]
        return qpos.copy(), qvel.copy()

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Return to rest under pretension at time 0; returns the first tracker measurement."""
        if seed is not None:
            self.seed = seed
        sensor_rng, load_rng = self._rngs(self.seed)
        self.actuation = LeadScrewActuation(self.design.actuation, load_rng)
        self.tracker = AuroraTracker(
            self.design.sensor, sensor_rng, self.design.geometry.feature_spacing_mm, self._sensor_noise_mm
        )
        qpos, qvel = self._rest_state()
        mujoco.mj_resetData(self.model, self._data)
        mujoco.mj_resetData(self._physics_model, self._physics)
        for data in (self._data, self._physics):
            data.qpos[:] = qpos
            data.qvel[:] = qvel
        self._set_ctrl(self.input_lower)
        self._tension = self.input_lower.copy()
        self._stiffening = np.zeros(self.model.nv)
        self._jacobian_age = 0
        self._physics.xfrc_applied[:] = 0.0
        mujoco.mj_kinematics(self.model, self._data)
        rest_tip = self._data.site_xpos[self._info.fibre_site].copy()
        half = self.design.tissue.size_mm[0] * 5e-4
        # Nominal tissue pose: facing the resting tip, ``tissue.standoff_mm`` in front of it along +x.
        self.tissue_home_mm = (
            rest_tip + np.array([self.design.tissue.standoff_mm * 1e-3 + half, 0, 0])
        ) * 1e3
        self._data.mocap_pos[self._info.tissue_mocap] = self.tissue_home_mm * 1e-3
        self._data.mocap_quat[self._info.tissue_mocap] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(self.model, self._data)
        mujoco.mj_forward(self._physics_model, self._physics)
        self._view_stale = False
        self.time = 0.0
        self._data.time = 0.0
        self._physics.time = 0.0
        self._command = self.input_lower.copy()
        position, rotation = self._tip_pose()
        for k in range(-(int(self.tracker._history_s / self.sample_period) + 1), 1):
            self.tracker.record(k * self.sample_period, position, rotation)
        self.applied_tensions = self.actuation.read_load_cells()
        return self.tracker.sample(self.time)

    # -------------------------------------------------------------- physics
    def _set_ctrl(self, tension: np.ndarray) -> None:
        self._data.ctrl[self._info.actuators] = tension

    def _set_damping(self, damping: np.ndarray) -> None:
        self._physics_model.dof_damping[:] = damping
        self.model.dof_damping[:] = damping

    def _physics_chunk(self, command: np.ndarray, advance_actuators: bool = True) -> None:
        tension = self.actuation.advance(command, self._chunk_duration) if advance_actuators else command
        self._apply_and_step(tension)

    def _stiffening_forces(self, qpos: np.ndarray) -> np.ndarray:
        """Notch-closing hardening (generalised force on every dof, N m)."""
        if self._stiffening_all_dofs:
            theta = qpos
        else:
            theta = qpos[self._bend_qpos]
        if self._stiffening_power == 2.0:  # the cubic default: no pow
            force = theta * theta
            force *= theta
        else:
            force = np.abs(theta)
            force **= self._stiffening_power
            force *= theta
        force *= self._stiffening_coef
        if self._stiffening_all_dofs:
            return force
        full = np.zeros(self.model.nv)
        full[self._info.bend_dofs] = force
        return full

    def _apply_and_step(self, tension: np.ndarray) -> None:
        """Apply the cable tensions (N, before friction) and the stiffening; integrate one interval."""
        qpos, qvel = self._qpos, self._qvel
        if self._jacobian_age == 0:
            # Cable Jacobian dL/dq at the mean substep of the next intervals (see the module notes).
            self._jacobian = self._cables.jacobian(qpos, qvel, self._lead)
            np.multiply(self._jacobian, 1.0 / _FRICTION_SPEED, out=self._friction_jacobian)
        self._jacobian_age = (self._jacobian_age + 1) % _JACOBIAN_INTERVAL
        if self._friction > 0:
            # Coulomb friction opposing each cable's sliding, smoothed below 10 mm/s: the tension
            # reaching the body rises while a cable pays out and drops while it is pulled in.
            # (Explicit, cheap; a MuJoCo tendon damping or frictionloss would cost 20-30 % of a step.)
            friction = np.dot(self._friction_jacobian, qvel, out=self._speed)  # speed / (10 mm/s)
            np.tanh(friction, out=friction)
            friction *= self._friction
            tension = friction + tension
        else:
            tension = np.array(tension, dtype=float)
        # The motors (gear -1, ctrl and force range [0, top]): cables pull, never push; -J^T T.
        if self._clamp_low:
            np.maximum(tension, 0.0, out=tension)
        if self._clamp_high:
            np.minimum(tension, self._max_force, out=tension)
        self._tension = tension
        cables = np.dot(tension, self._jacobian, out=self._qfrc)
        if self.design.stiffness.stiffening_gain <= 0:
            np.negative(cables, out=self._qfrc_applied)
            mujoco.mj_step(self._physics_model, self._physics, nstep=self._chunk)
            return
        # a fast joint: the stiffening follows every step (see _SUBSTEP_SPEED)
        fast = self._chunk > 1 and float(np.abs(qvel).max()) > _SUBSTEP_SPEED
        for _ in range(self._chunk if fast else 1):
            self._stiffening = self._stiffening_forces(qpos)
            np.subtract(self._stiffening, cables, out=self._qfrc_applied)
            mujoco.mj_step(self._physics_model, self._physics, nstep=1 if fast else self._chunk)

    def _sync_view(self) -> None:
        """Bring :attr:`data` (the full model) to the physics state: time, positions, velocities,
        kinematics, the motors' controls and the stiffening in ``qfrc_applied`` now; tendon paths,
        ``actuator_force`` and velocity-stage quantities when :attr:`data` is next read."""
        model, data, physics = self.model, self._data, self._physics
        data.time = physics.time
        data.qpos[:] = physics.qpos
        data.qvel[:] = physics.qvel
        data.qfrc_applied[:] = self._stiffening
        self._set_ctrl(self._tension)
        mujoco.mj_kinematics(model, data)
        self._view_stale = True

    @property
    def data(self) -> mujoco.MjData:
        """The full model's ``MjData`` in step with the physics (see the class notes)."""
        if self._view_stale:
            model, data = self.model, self._data
            for stage in (
                mujoco.mj_comPos,
                mujoco.mj_tendon,
                mujoco.mj_transmission,
                mujoco.mj_fwdVelocity,
                mujoco.mj_fwdActuation,
            ):
                stage(model, data)
            self._view_stale = False
        return self._data

    def _tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        site = self._physics_fibre_site
        return self._physics.site_xpos[site] * 1e3, self._physics.site_xmat[site].reshape(3, 3).copy()

    def _check_command(self, tensions: np.ndarray) -> np.ndarray:
        command = np.asarray(tensions, dtype=float)
        if command.shape != (4,):
            raise ValueError(
                f"`tensions` must have shape (4,) for {self.input_names}; received {command.shape}"
            )
        low, high = self.input_lower, self.input_upper
        if not ((command >= low - 1e-9).all() and (command <= high + 1e-9).all()):  # NaN fails too
            for k, name in enumerate(self.input_names):
                value = command[k]
                if not np.isfinite(value) or value < low[k] - 1e-9 or value > high[k] + 1e-9:
                    raise ValueError(
                        f"input `{name}` must be a tension in [{low[k]:g}, {high[k]:g}] N; received {value!r}"
                    )
        return np.minimum(np.maximum(command, low), high)

    def step(self, tensions: np.ndarray) -> np.ndarray:
        """Hold ``tensions`` (N) one tracker period; returns the tracker measurement (6,), NaN if dropped."""
        command = self._check_command(tensions)
        self._command = command
        chunks = self._chunks_per_sample
        start = self.time
        schedule = self.actuation.advance_many(command, self._chunk_duration, chunks)
        xpos, xmat, period = self._tip_xpos, self._tip_xmat, self.sample_period
        positions, rotations = np.empty((chunks, 3)), np.empty((chunks, 9))
        for k in range(chunks):
            self._apply_and_step(schedule[k])
            positions[k] = xpos
            rotations[k] = xmat
        positions *= 1e3
        times = [start + (k + 1) * period / chunks for k in range(chunks)]
        self._check_stable(
            f"between t = {start:.4f} s and {start + self.sample_period:.4f} s under the command "
            f"{command.tolist()} N"
        )
        self.tracker.record_many(times, positions, rotations.reshape(chunks, 3, 3))
        self._sync_view()
        self.time = start + self.sample_period
        self.applied_tensions = self.actuation.read_load_cells()
        return self.tracker.sample(self.time)

    # ---------------------------------------------------------------- views
    @property
    def latency_s(self) -> float:
        """The simulated tracker's latency (s): what :func:`ssmpc.closed_loop.track` delays the
        reference by so that the true tip, not the late measurement, is on time."""
        return float(self.design.sensor.latency_s)

    def true_measurement(self) -> np.ndarray:
        """Noise-free, latency-free tip points now (6,), mm, world frame."""
        position, rotation = self._tip_pose()
        return np.concatenate([position, position - self.design.geometry.feature_spacing_mm * rotation[:, 0]])

    def tip_rotation(self) -> np.ndarray:
        """Rotation matrix (3, 3) of the fibre tip frame (column 0: the fibre axis)."""
        return self._tip_pose()[1]

    @property
    def twist_angle(self) -> float:
        """Twist of the tip about its own axis relative to the base (rad)."""
        rotation = self.tip_rotation()
        # Remove the bending part: the rotation taking x to the tip axis without spin.
        axis = rotation[:, 0]
        v = np.cross([1.0, 0.0, 0.0], axis)
        c = float(axis[0])
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        bend = np.eye(3) + vx + vx @ vx / (1.0 + c)
        spin = bend.T @ rotation
        return math.atan2(spin[2, 1], spin[1, 1])

    @property
    def tendon_forces(self) -> np.ndarray:
        """Tension (N) each cable exerts on the body now (never negative: cables do not push)."""
        return self.data.actuator_force[self._info.actuators].copy()

    def push_tip(self, force_n: np.ndarray | None) -> None:
        """Push the tip cap with a constant force (N, world frame), like a finger; ``None`` lets go.

        The force acts until changed (also through :meth:`step` and :meth:`settle`); letting go is
        instantaneous, as when the real tip is deflected by hand and released. ``reset`` removes it.
        """
        if force_n is None:
            self._physics.xfrc_applied[self._tip_body, :3] = 0.0
            return
        force = np.asarray(force_n, dtype=float)
        if force.shape != (3,) or not np.all(np.isfinite(force)):
            raise ValueError(f"`force_n` must be 3 finite numbers (N) or None; received {force_n!r}")
        self._physics.xfrc_applied[self._tip_body, :3] = force

    def settle(self, tensions: np.ndarray, duration: float, damping_scale: float = 1.0) -> np.ndarray:
        """Hold ``tensions`` for ``duration`` s (time advances); returns the last measurement.

        ``damping_scale > 1`` damps the body meanwhile, like a hand holding the tip still
        (protocol helper to reach a held deflection quickly); the damping is restored after.
        """
        if not np.isfinite(damping_scale) or damping_scale < 1:
            raise ValueError(f"`damping_scale` must be >= 1; received {damping_scale!r}")
        damping = self._physics_model.dof_damping.copy()
        self._set_damping(damping * damping_scale)
        try:
            measurement = self.tracker.last_measurement
            for _ in range(max(1, round(duration / self.sample_period))):
                measurement = self.step(tensions)
        finally:
            self._set_damping(damping)
        return measurement
