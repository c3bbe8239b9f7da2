"""Check that a change to the testbed plant keeps its behaviour: tip trajectories, old vs new.

    python benchmarks/check_testbed_equivalence.py --save REF.npz      # with the old code
    python benchmarks/check_testbed_equivalence.py --compare REF.npz   # with the new code [--json]
    python benchmarks/check_testbed_equivalence.py --one-model         # self-contained [--json]

``--one-model`` runs the same scenarios a second time with :class:`OneModelPlant`, the plant's
physics as it was before the cable forces moved out of ``mj_tendon`` (the full model with its
tendon motors integrated directly, implicitfast, friction and stiffening per update interval,
tip read from the same data), and compares the two.

Scenarios (noise-free tracker, no dropped frames, true tip points at every 40 Hz sample):
four free decays of the collect protocol (hold with a steadying hand, release, 2.5 s), two
forced runs (periodic and smooth random tensions, 6 s), the decays and one forced run without
gravity, one decay of ``diamond_90A`` (different tension range), a decay and a forced run of
``rectangular_70A`` (stiffening exponent 5), and a forced run of ``diamond_70A`` without cable
friction and notch stiffening. Reported per scenario: the largest distance (mm) between the
reference and the new tip points (both feature points); passes if every one is well within
the sensor noise (``--tolerance``, 0.01 mm; the tracker noise is 0.02 mm).
"""

from __future__ import annotations

import argparse
import sys
import time

import mujoco
import numpy as np

from ssmpc.cli.common import print_json
from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.design import resolve_design
from ssmpc.testbed.protocols import ProtocolConfig, decay_tensions, forced_tensions


class OneModelPlant(TestbedPlant):
    """The plant's physics before the speed-up: the full model (tendon motors) integrated directly."""

    def __init__(self, *args, **kwargs) -> None:
        self._one_model = False  # the rest state (cached, shared) comes from TestbedPlant
        super().__init__(*args, **kwargs)
        self._physics_model, self._physics = self.model, self._data
        self._qpos, self._qvel = self._data.qpos, self._data.qvel
        site = self._info.fibre_site
        self._physics_fibre_site = site
        self._tip_xpos, self._tip_xmat = self._data.site_xpos[site], self._data.site_xmat[site]
        self._one_model = True
        self.reset()

    def _apply_and_step(self, tension: np.ndarray) -> None:
        if not self._one_model:
            return super()._apply_and_step(tension)
        model, data, info = self.model, self._data, self._info
        friction = self.design.damping.cable_friction_n
        if friction > 0:
            tension = np.maximum(tension + friction * np.tanh(data.ten_velocity[info.tendons] / 1e-2), 0.0)
        data.ctrl[info.actuators] = self._tension = tension
        stiff = self.design.stiffness
        if stiff.stiffening_gain > 0:
            theta = data.qpos[self._bend_qpos]
            ratio = np.abs(theta) / info.closing_angle
            data.qfrc_applied[info.bend_dofs] = (
                -stiff.stiffening_gain
                * info.bend_stiffness
                * theta
                * ratio ** (stiff.stiffening_exponent - 1)
            )
        mujoco.mj_step(model, data, nstep=self._chunk)

    def _sync_view(self) -> None:
        if not self._one_model:
            return super()._sync_view()
        self._view_stale = False  # model and physics are the same data


def _decay(plant: TestbedPlant, hold: np.ndarray, config: ProtocolConfig) -> np.ndarray:
    plant.reset()
    plant.settle(hold, 0.6 * config.hold_s, damping_scale=8.0)
    plant.settle(hold, 0.4 * config.hold_s)
    rows = [plant.true_measurement()]
    for _ in range(int(round(config.decay_duration_s / plant.sample_period))):
        plant.step(plant.input_lower)
        rows.append(plant.true_measurement())
    return np.array(rows)


def _forced(plant: TestbedPlant, index: int, duration: float) -> np.ndarray:
    count = int(round(duration / plant.sample_period))
    tensions, _ = forced_tensions(plant, index, np.arange(count) * plant.sample_period, 1.0, 0, 2.0)
    plant.reset()
    rows = [plant.true_measurement()]
    for u in tensions:
        plant.step(u)
        rows.append(plant.true_measurement())
    return np.array(rows)


def scenarios(plant_class: type[TestbedPlant] = TestbedPlant) -> dict[str, np.ndarray]:
    """Tip trajectories (samples, 6) mm of every scenario."""
    TestbedPlant = plant_class  # noqa: N806
    config = ProtocolConfig()
    out: dict[str, np.ndarray] = {}
    for label, gravity in (("", None), ("nogravity_", (0.0, 0.0, 0.0))):
        plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0, gravity=gravity)
        holds = decay_tensions(plant.design, 18, 0, config.decay_fraction)
        for k in (0, 5, 9, 13):
            out[f"{label}decay{k:02d}"] = _decay(plant, holds[k], config)
        for k in (0, 1) if not label else (1,):
            out[f"{label}forced{k:02d}"] = _forced(plant, k, 6.0)
    stiff = TestbedPlant("diamond_90A", sensor_noise_mm=0.0, dropout_probability=0.0)
    out["diamond_90A_decay03"] = _decay(
        stiff, decay_tensions(stiff.design, 18, 0, config.decay_fraction)[3], config
    )
    # Another stiffening exponent (5), and a design without friction and stiffening.
    rect = TestbedPlant("rectangular_70A", sensor_noise_mm=0.0, dropout_probability=0.0)
    out["rectangular_70A_decay07"] = _decay(
        rect, decay_tensions(rect.design, 18, 0, config.decay_fraction)[7], config
    )
    out["rectangular_70A_forced00"] = _forced(rect, 0, 4.0)
    plain = resolve_design("diamond_70A").replace(
        damping={"cable_friction_n": 0.0}, stiffness={"stiffening_gain": 0.0}
    )
    linear = TestbedPlant(plain, sensor_noise_mm=0.0, dropout_probability=0.0)
    out["linear_frictionless_forced01"] = _forced(linear, 1, 4.0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="PATH", help="record the scenarios into an NPZ file")
    group.add_argument("--compare", metavar="PATH", help="compare with a recorded NPZ file")
    group.add_argument("--one-model", action="store_true", help="compare with OneModelPlant")
    parser.add_argument("--tolerance", type=float, default=0.01, help="mm; the sensor noise is 0.02 mm")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    start = time.process_time()
    runs = scenarios()
    cpu = time.process_time() - start
    if args.save:
        np.savez(args.save, **runs)
        print(f"saved {len(runs)} scenarios to {args.save} ({cpu:.1f} s CPU)")
        return
    if args.one_model:
        start = time.process_time()
        reference = scenarios(OneModelPlant)
        result: dict = {"reference": "one-model", "reference_cpu_s": time.process_time() - start}
    else:
        with np.load(args.compare) as stored:
            reference = {name: stored[name] for name in stored.files}
        result = {"reference": str(args.compare)}
    missing = sorted(set(reference) ^ set(runs))
    if missing:
        raise SystemExit(f"scenarios differ between the reference and this run: {missing}")
    result.update(
        {"tolerance_mm": args.tolerance, "cpu_s": cpu, "max_difference_mm": {}, "motion_range_mm": {}}
    )
    for name, old in reference.items():
        new = runs[name]
        diff = np.maximum(
            np.linalg.norm(old[:, :3] - new[:, :3], axis=1),
            np.linalg.norm(old[:, 3:] - new[:, 3:], axis=1),
        )
        result["max_difference_mm"][name] = float(diff.max())
        result["motion_range_mm"][name] = float(np.ptp(old[:, :3], axis=0).max())
    worst = max(result["max_difference_mm"].values())
    result["worst_mm"] = worst
    result["passed"] = bool(worst <= args.tolerance)
    if args.json:
        print_json(result)
    else:
        for name, value in result["max_difference_mm"].items():
            motion = result["motion_range_mm"][name]
            print(f"{name:<28} max |old - new| {value:.5f} mm   (motion {motion:.1f} mm)")
        verdict = "PASS" if result["passed"] else "FAIL"
        print(f"worst {worst:.5f} mm, tolerance {args.tolerance} mm: {verdict} ({result['reference']})")
    sys.exit(0 if result["passed"] else 1)


if __name__ == "__main__":
    main()
