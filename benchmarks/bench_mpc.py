"""MPC step benchmark: ssmpc RTI (prepare / feedback phases) vs CasADi sqpmethod+qrqp RTI, IPOPT and,
when acados' Python interface is importable, acados SQP_RTI; one core.

Thin wrapper around :func:`ssmpc.control.benchmark.run_mpc_benchmark` (the same code as
``ssmpc bench mpc``); prints a table (and the per-phase breakdown of our RTI), or JSON rows with
``--json``.

    python benchmarks/bench_mpc.py [--model ssm|real|synthetic|MODEL.npz] [--horizons 10 20 50]
        [--steps 200] [--solvers ...] [--derivatives auto|numpy|casadi] [--json]

The default model is an SSM fitted in memory on a quick seeded testbed collection of
``diamond_70A`` (~10 s before the timing starts); ``--model real`` the SSM of the bundled real
measurements (14 states); ``--model synthetic`` the 3-state polynomial test model. acados needs
its own virtual environment (see the README, "acados comparison").
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ssmpc.cli.bench_commands import register  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_mpc")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(["bench", "mpc", *(sys.argv[1:] if argv is None else argv)])
    return int(args.handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
