"""Your own manipulator: a plant written in a few lines, its data, an SSM fitted to them, the MPC.

    python examples/custom_plant.py [--quick]

Anything with ``measurement_names``, ``input_names``, ``input_lower``, ``input_upper``,
``sample_period``, ``reset(seed)`` and ``step(command)`` is a plant (:class:`ssmpc.Plant`): a real
robot's driver or, here, a two-axis Duffing oscillator behind first-order cable actuators. The
script records free decays and forced runs from it, fits an SSM by the common procedure (the shared
fitting defaults and input path of ``ssmpc fit``), tunes its MPC on one circle by the common grid (as
``ssmpc tune``) and tracks another circle of tip positions with it.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

import ssmpc

TENSIONS = ("tension_y_pos", "tension_y_neg", "tension_z_pos", "tension_z_neg")


class DuffingArm:
    """Tip (mm) of a stiffening two-axis oscillator pulled by four cables through a 30 ms lag."""

    measurement_names = ("tip_x", "tip_y", "tip_z")
    input_names = TENSIONS

    def __init__(self, noise_mm: float = 0.02, seed: int = 0) -> None:
        self.sample_period = 0.025
        self.input_lower = np.full(4, 0.5)
        self.input_upper = np.full(4, 3.0)
        self.noise_mm = noise_mm
        self.omega, self.zeta, self.lag_s = 2 * math.pi * 3.0, 0.08, 0.03
        self.reset(seed)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self._rng = np.random.default_rng(seed)
        self.state = np.zeros(6)  # deflection y, z (mm), their rates, actuator forces y, z (N)
        return self._measure()

    def _rhs(self, s: np.ndarray, drive: np.ndarray) -> np.ndarray:
        q, v, a = s[0:2], s[2:4], s[4:6]
        w2 = self.omega**2
        accel = -w2 * (q + 0.004 * q**3) - 2 * self.zeta * self.omega * v + 5.0 * w2 * a
        return np.concatenate([v, accel, (drive - a) / self.lag_s])

    def step(self, command: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(command, float), self.input_lower, self.input_upper)
        drive = np.array([u[0] - u[1], u[2] - u[3]])
        h = self.sample_period / 10
        for _ in range(10):  # RK4 substeps
            k1 = self._rhs(self.state, drive)
            k2 = self._rhs(self.state + 0.5 * h * k1, drive)
            k3 = self._rhs(self.state + 0.5 * h * k2, drive)
            k4 = self._rhs(self.state + h * k3, drive)
            self.state = self.state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return self._measure()

    def _measure(self) -> np.ndarray:
        y, z = self.state[0], self.state[1]
        tip = np.array([100.0 - 0.01 * (y * y + z * z), y, z])
        return tip + self.noise_mm * self._rng.standard_normal(3)


def record(plant: DuffingArm, tensions: np.ndarray, kind: str) -> ssmpc.Trajectory:
    """Drive ``plant`` with ``tensions`` (samples, 4) and record what it measures."""
    z = [plant.step(u) for u in tensions]
    time = np.arange(len(tensions)) * plant.sample_period
    return ssmpc.Trajectory(
        time, np.array(z), tensions, plant.measurement_names, plant.input_names, metadata={"kind": kind}
    )


def collect(plant: DuffingArm, n_decays: int, forced_s: float, seed: int = 0) -> tuple[list, list]:
    """Decays: hold a random pull for 1 s, release to the pretension, record 2 s. Forced runs:
    smooth random tensions (two runs of ``forced_s`` seconds)."""
    rng = np.random.default_rng(seed)
    rest = plant.input_lower.copy()
    dt = plant.sample_period
    decays = []
    for _ in range(n_decays):
        plant.reset(int(rng.integers(1 << 31)))
        hold = rest + rng.uniform(0, 1, 4) * (plant.input_upper - rest)
        for _ in range(int(1.0 / dt)):
            plant.step(hold)
        decays.append(record(plant, np.tile(rest, (int(2.0 / dt), 1)), "decay"))
    forced = []
    n = int(forced_s / dt)
    for _ in range(2):
        plant.reset(int(rng.integers(1 << 31)))
        knots = rng.uniform(0, 1, (n // 8 + 2, 4))
        smooth = np.column_stack([np.interp(np.arange(n) / 8, np.arange(len(knots)), k) for k in knots.T])
        forced.append(record(plant, rest + smooth * (plant.input_upper - rest), "forced"))
    return decays, forced


def circle(radius_mm: float, period_s: float, dt: float) -> ssmpc.Trajectory:
    """A periodic reference of tip positions on the arm's reachable surface."""
    time = np.arange(int(2 * period_s / dt)) * dt
    y, z = radius_mm * np.cos(2 * np.pi * time / period_s), radius_mm * np.sin(2 * np.pi * time / period_s)
    tip = np.column_stack([100.0 - 0.01 * (y * y + z * z), y, z])
    names = ("tip_x", "tip_y", "tip_z")
    return ssmpc.Trajectory(time, tip, measurement_names=names, metadata={"period_s": period_s})


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="less data, a search-free SSM, no tuning, a short run"
    )
    args = parser.parse_args(argv)

    plant = DuffingArm()
    decays, forced = collect(plant, n_decays=6 if args.quick else 12, forced_s=12.0 if args.quick else 30.0)
    if args.quick:  # a linear SSM with fixed hyper-parameters behind a fixed 25 ms input lag
        from ssmpc.models.input_path import InputPathModel

        model = InputPathModel("ssm", {"n_state": 4, "order": 1, "alpha": 1e-4}, input_lag=0.025)
        model.fit(decays, forced)
    else:  # the common procedure: every searched choice by cross-validation, the input path's too
        model, _ = ssmpc.fit_model("ssm", decays, forced)
    print(f"SSM of the custom arm: {model.n_state_} states, rest input {model.input_rest_} N")
    settings = None
    if not args.quick:  # the common tuning grid, on another circle than the one tracked below
        tuned = ssmpc.tune_controller(plant, model, circle(3.0, 3.0, plant.sample_period), duration=6.0)
        settings = tuned.best
        print(f"tuned: cost {settings.cost}, r {settings.r_weight:g}, estimator {settings.estimator}")
    reference = circle(4.0, 2.0, plant.sample_period)
    result = ssmpc.track(plant, model, reference, settings, duration=6.0)
    print(f"circle of 4 mm: mean tip error {result.metrics['mean_error_mm']:.3f} mm")
    return result.metrics


if __name__ == "__main__":
    main()
