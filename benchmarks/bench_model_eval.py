"""Model-evaluation benchmark: one call of ``rhs`` + ``rhs_jacobians`` on the MPC's 20 stages.

The SSM of the real robot (n_state 4, order 2, the paper's settings) fitted on the real decays and
the first forced run; prints the best and median time of one 20-stage call (best of ``--repeat``
calls, ~0.08 ms on the 2-core machine), or JSON with ``--json``. The unit test
``tests/test_ssm_interface.py`` checks that the call is one batched evaluation, not its speed.

    python benchmarks/bench_model_eval.py [--stages 20] [--repeat 200] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ssmpc.datasets import load_real_data  # noqa: E402
from ssmpc.models.ssm import SSMModel  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stages", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    decays, forced = load_real_data()
    model = SSMModel(n_state=4, order=2, alpha=1e-6, control_fit="derivative").fit(decays, forced[:1])
    x = np.zeros((args.stages, model.n_state_)) + 0.1 * model.state_scale_
    u = np.zeros((args.stages, model.n_input_))
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        model.rhs(x, u)
        model.rhs_jacobians(x, u)
        times.append(time.perf_counter() - start)
    row = {
        "stages": args.stages,
        "repeat": args.repeat,
        "best_ms": 1e3 * float(np.min(times)),
        "median_ms": 1e3 * float(np.median(times)),
    }
    if args.json:
        print(json.dumps(row))
    else:
        print(f"{args.stages} stages: best {row['best_ms']:.4f} ms, median {row['median_ms']:.4f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
