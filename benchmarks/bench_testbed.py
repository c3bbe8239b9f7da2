"""Benchmark of the testbed: real-time factor of a design on one core and the wall time of collect.

    python benchmarks/bench_testbed.py [--design diamond_70A] [--seconds 10] [--repeats 3]
                                       [--quick] [--skip-collect] [--json]

Prints the real-time factor of ``TestbedPlant.step`` (physics + actuation, friction, stiffening,
cable forces, tracker) under smooth tensions, and of the raw MuJoCo steps alone: of the
cable-free model the plant integrates (``physics_*``; ``physics_integrator``: Euler, bit-identical
to the design's implicitfast without cables) and of the full model with the four 15-site tendon
motors (``full_model_physics_*``, what the plant integrated before its cable forces moved out of
``mj_tendon``). Each is measured ``--repeats`` times over ``--seconds``
simulated seconds, by wall clock and by this process's CPU time (``*_cpu``); the figures are the
best repeat (the least disturbed by other processes on a shared machine), ``*_median`` the
median. Also the wall time of ``ssmpc collect`` for one design (into a temporary directory).
Goals: >= 20x, <= 60 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

# One core: keep BLAS from spreading (MuJoCo itself is single-threaded here).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ssmpc.cli.common import print_json  # noqa: E402
from ssmpc.testbed import TestbedPlant  # noqa: E402
from ssmpc.testbed.protocols import collect_all  # noqa: E402

_INTEGRATORS = {0: "Euler", 1: "RK4", 2: "implicit", 3: "implicitfast"}


def _timed(run, repeats: int) -> tuple[list[float], list[float]]:
    walls, cpus = [], []
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        run()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    return walls, cpus


def _factors(prefix: str, seconds: float, walls: list[float], cpus: list[float]) -> dict[str, float]:
    return {
        f"{prefix}realtime_factor": seconds / min(walls),
        f"{prefix}realtime_factor_cpu": seconds / min(cpus),
        f"{prefix}realtime_factor_median": seconds / statistics.median(walls),
        f"{prefix}realtime_factor_cpu_median": seconds / statistics.median(cpus),
    }


def realtime_factors(design: str, seconds: float, repeats: int = 3) -> dict[str, float]:
    """Real-time factors of the plant and of the raw physics (best and median of ``repeats``)."""
    plant = TestbedPlant(design, seed=0)
    steps = int(round(seconds / plant.sample_period))
    rng = np.random.default_rng(0)
    span = plant.input_upper - plant.input_lower
    targets = plant.input_lower + span * 0.5 * (
        1 + np.sin(np.outer(np.arange(steps) * 0.05, [1, 1.3, 0.7, 1.1]) + rng.uniform(0, 6, 4))
    )
    targets = np.clip(targets, plant.input_lower, plant.input_upper)

    def run_plant() -> None:
        plant.reset()
        for u in targets:
            plant.step(u)

    simulated = steps * plant.sample_period
    out: dict[str, float] = {
        "simulated_s": simulated,
        "repeats": repeats,
        "timestep_s": plant.model.opt.timestep,
        "integrator": plant.design.simulation.integrator,
        "physics_integrator": _INTEGRATORS.get(int(plant._physics_model.opt.integrator), "?"),
    }
    out.update(_factors("plant_", simulated, *_timed(run_plant, repeats)))
    physics_steps = int(round(seconds / plant.model.opt.timestep))
    for prefix, model in (("physics_", plant._physics_model), ("full_model_physics_", plant.model)):
        data = mujoco.MjData(model)
        data.qpos[:] = plant.data.qpos
        data.ctrl[:] = 0.0 if model.nu == 0 else plant.input_lower[0]
        walls, cpus = _timed(lambda m=model, d=data: mujoco.mj_step(m, d, nstep=physics_steps), repeats)
        out.update(_factors(prefix, physics_steps * model.opt.timestep, walls, cpus))
        out[f"{prefix}us_per_step"] = min(walls) / physics_steps * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument(
        "--seconds", type=float, default=10.0, help="simulated seconds per repeat for the real-time factor"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="repeats; the best and the median are reported"
    )
    parser.add_argument(
        "--quick", action="store_true", help="time `collect --quick` instead of the full collect"
    )
    parser.add_argument("--skip-collect", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1; received {args.repeats}")
    if not args.seconds > 0:
        parser.error(f"--seconds must be positive; received {args.seconds}")
    result: dict = {
        "design": args.design,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    result.update(realtime_factors(args.design, args.seconds, args.repeats))
    result["realtime_goal"] = 20.0
    if not args.skip_collect:
        with tempfile.TemporaryDirectory() as tmp:
            cpu0, wall0 = time.process_time(), time.perf_counter()
            summary = collect_all(args.design, tmp, seed=0, quick=args.quick, progress=not args.json)
            result["collect_quick"] = bool(args.quick)
            result["collect_wall_s"] = time.perf_counter() - wall0
            result["collect_cpu_s"] = time.process_time() - cpu0
            result["collect_counts"] = summary["counts"]
            result["collect_goal_s"] = 60.0
    result["load_average_1min_after"] = os.getloadavg()[0]
    if args.json:
        print_json(result)
    else:
        for key, value in result.items():
            print(f"{key:<38} {value:.4g}" if isinstance(value, float) else f"{key:<38} {value}")


if __name__ == "__main__":
    main()
