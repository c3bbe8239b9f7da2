"""The SSM model on the simulated testbed (default design diamond_70A), end to end (slow).

Fit on 12 of 18 decays (released by hand, the default) and 4 of 8 forced runs; predict the
held-out ones open loop from their first samples. The default SSM (behind the shared input path,
its lag, features and creep set chosen on the training runs) without a dead time. Measured on the
development machine (seed 0): held-out decays NMTE 1.36 % against the tracker's record (0.02 mm
frame noise, the designs' calibrated value) and 1.24 % against the noise-free truth; held-out
whole 15 s forced runs 1.46 mm mean error (NMTE 7.8 %; the path chose a 50 ms lag, no creep, linear
features: the tensions are one-sided), the SSM alone (its own input path: no lag) 3.13 mm. The
former default SSM with its own lag gave the same 1.46 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.models import prediction_errors
from ssmpc.models.delay import fit_model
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
    train = [d for i, d in enumerate(decays) if i % 3], [f for i, f in enumerate(forced) if i % 2]
    model, report = fit_model("ssm", *train, {}, input_delay=0)
    assert report["input_lag"] == 0.05 and report["creep_time_constants"] == []
    ssm = model.inner_
    assert ssm.n_chart_ == 4 and np.all(ssm.linear_eigenvalues().real < 0)
    held = [decays[i] for i in test_d]
    predicted = [model.predict(d) for d in held]
    versus_record = prediction_errors(held, predicted, skip=model.n_history_)
    assert versus_record["nmte_percent"] <= 3.0  # the criterion; measured 1.36 %
    assert versus_record["mean_error_mm"] < 0.12  # measured 0.089 mm
    versus_truth = prediction_errors([truth[i] for i in test_d], predicted, skip=model.n_history_)
    assert versus_truth["nmte_percent"] < 1.6  # measured 1.24 %
    held_f = forced[::2]
    errors = prediction_errors(held_f, [model.predict(f) for f in held_f], skip=model.n_history_)
    alone = SSMModel().fit(*train)
    alone_errors = prediction_errors(held_f, [alone.predict(f) for f in held_f], skip=alone.n_history_)
    assert errors["mean_error_mm"] < 1.7 and errors["nmte_percent"] < 9.0  # measured 1.46 mm, 7.8 %
    assert alone_errors["mean_error_mm"] > 1.5 * errors["mean_error_mm"]  # measured 3.13 mm
