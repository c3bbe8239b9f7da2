"""The SSM model on the simulated testbed (default design diamond_70A), end to end (slow).

Fit on 12 of 18 decays (release transient of 0.075 s trimmed) and 4 of 8 forced runs; predict
the held-out ones open loop. Measured on the development machine (see
``benchmarks/bench_fit.py --holdout --trim 0.075``): held-out decays NMTE 2.8 % against the
noise-free tracker (5.4 % against the noisy measurements, whose 0.1 mm noise is the floor),
held-out forced runs 1.35 mm mean error (NMTE 7.2 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.datasets import Trajectory
from ssmpc.models import prediction_errors
from ssmpc.models.ssm import SSMModel

TRIM = 0.075


@pytest.mark.slow
def test_testbed_held_out_decays_and_forced_runs() -> None:
    from ssmpc.testbed.design import resolve_design
    from ssmpc.testbed.protocols import collect_decays, collect_forced

    design = resolve_design("diamond_70A")
    clean = design.replace(sensor={"noise_mm": 0.0, "dropout_probability": 0.0})
    decays = collect_decays(design, seed=0, progress=False)
    truth = collect_decays(clean, seed=0, progress=False)
    forced = collect_forced(design, seed=0, progress=False)
    assert len(decays) == 18 and len(forced) == 8

    def trim(t: Trajectory) -> Trajectory:
        return t.slice(int(np.searchsorted(t.time, t.time[0] + TRIM - 1e-9)))

    test_d = list(range(0, 18, 3))
    model = SSMModel(decay_trim=TRIM).fit(
        [d for i, d in enumerate(decays) if i % 3], [f for i, f in enumerate(forced) if i % 2]
    )
    assert model.n_chart_ == 4 and np.all(model.linear_eigenvalues().real < 0)
    held = [trim(decays[i]) for i in test_d]
    predicted = [model.predict(d) for d in held]
    versus_truth = prediction_errors([trim(truth[i]) for i in test_d], predicted, skip=model.n_history_)
    assert versus_truth["nmte_percent"] <= 3.5
    versus_noisy = prediction_errors(held, predicted, skip=model.n_history_)
    assert versus_noisy["mean_error_mm"] < 0.25
    held_f = forced[::2]
    errors = prediction_errors(held_f, [model.predict(f) for f in held_f], skip=model.n_history_)
    assert errors["mean_error_mm"] < 1.6 and errors["nmte_percent"] < 9.0
