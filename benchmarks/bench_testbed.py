"""Benchmark of the testbed: real-time factor of a design on one core and the wall time of collect.

    python benchmarks/bench_testbed.py [--design diamond_70A] [--seconds 20] [--quick]
                                       [--skip-collect] [--json]

Prints the real-time factor of the raw MuJoCo step (physics only) and of ``TestbedPlant.step``
(physics + actuation, friction, stiffening, tracker) under smooth tensions, by wall clock and by
this process's CPU time (``*_cpu``: what one uncontended core gives on a shared machine), and
the wall time of ``ssmpc collect`` for one design (into a temporary directory).
Goals: >= 20x, <= 60 s.
"""

from __future__ import annotations

import argparse
import os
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


def realtime_factors(design: str, seconds: float) -> dict[str, float]:
    plant = TestbedPlant(design, seed=0)
    steps = int(round(seconds / plant.sample_period))
    rng = np.random.default_rng(0)
    span = plant.input_upper - plant.input_lower
    targets = plant.input_lower + span * 0.5 * (
        1 + np.sin(np.outer(np.arange(steps) * 0.05, [1, 1.3, 0.7, 1.1]) + rng.uniform(0, 6, 4))
    )
    start, cpu = time.perf_counter(), time.process_time()
    for u in targets:
        plant.step(np.clip(u, plant.input_lower, plant.input_upper))
    plant_wall, plant_cpu = time.perf_counter() - start, time.process_time() - cpu
    physics_steps = int(round(seconds / plant.model.opt.timestep))
    start, cpu = time.perf_counter(), time.process_time()
    mujoco.mj_step(plant.model, plant.data, nstep=physics_steps)
    raw_wall, raw_cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "simulated_s": seconds,
        "timestep_s": plant.model.opt.timestep,
        "integrator": plant.design.simulation.integrator,
        "plant_realtime_factor": seconds / plant_wall,
        "plant_realtime_factor_cpu": seconds / plant_cpu,
        "physics_realtime_factor": physics_steps * plant.model.opt.timestep / raw_wall,
        "physics_realtime_factor_cpu": physics_steps * plant.model.opt.timestep / raw_cpu,
        "us_per_physics_step": raw_wall / physics_steps * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="simulated seconds for the real-time factor"
    )
    parser.add_argument(
        "--quick", action="store_true", help="time `collect --quick` instead of the full collect"
    )
    parser.add_argument("--skip-collect", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result: dict = {
        "design": args.design,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    result.update(realtime_factors(args.design, args.seconds))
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
    if args.json:
        print_json(result)
    else:
        for key, value in result.items():
            print(f"{key:<26} {value:.4g}" if isinstance(value, float) else f"{key:<26} {value}")


if __name__ == "__main__":
    main()
