"""The SSM model on the simulated testbed (default design diamond_70A), end to end (slow).

Fit on 12 of 18 decays (released by hand, the default) and 4 of 8 forced runs; predict the
held-out ones open loop from their first samples. Measured on the development machine (seed 0,
``benchmarks/bench_fit.py --holdout`` on ``ssmpc collect`` data): held-out decays NMTE 1.36 %
against the tracker's record (0.02 mm frame noise, the designs' calibrated value) and 1.24 %
against the noise-free truth; held-out whole 15 s forced runs 1.46 mm mean error (NMTE 7.8 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.models import prediction_errors
from ssmpc.models.ssm import SSMModel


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

    test_d = list(range(0, 18, 3))
    model = SSMModel().fit(
        [d for i, d in enumerate(decays) if i % 3], [f for i, f in enumerate(forced) if i % 2]
    )
    assert model.n_chart_ == 4 and np.all(model.linear_eigenvalues().real < 0)
    held = [decays[i] for i in test_d]
    predicted = [model.predict(d) for d in held]
    versus_record = prediction_errors(held, predicted, skip=model.n_history_)
    assert versus_record["nmte_percent"] <= 3.0  # the criterion; measured 1.36 %
    assert versus_record["mean_error_mm"] < 0.12  # measured 0.089 mm
    versus_truth = prediction_errors([truth[i] for i in test_d], predicted, skip=model.n_history_)
    assert versus_truth["nmte_percent"] < 1.6  # measured 1.24 %
    held_f = forced[::2]
    errors = prediction_errors(held_f, [model.predict(f) for f in held_f], skip=model.n_history_)
    assert errors["mean_error_mm"] < 1.7 and errors["nmte_percent"] < 9.0  # measured 1.46 mm, 7.8 %
