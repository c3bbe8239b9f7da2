"""Input dead time, the same for every surrogate.

A tracker that reports 30 ms late and lead screws that lag the command make the measured tip
answer a tension command a few samples late. A polynomial or linear model without memory of past
inputs cannot represent a dead time, so it is added outside the model: the model is fitted on
forced runs whose inputs are shifted by ``d`` samples (the input applied at sample ``k`` is taken
to act from ``k + d``: ``model.fit(..., input_delay=d)``), ``input_delay_`` records it,
predictions shift their inputs the same way, and the closed loop predicts the state ``d`` samples
ahead with the inputs already sent before it plans (see :mod:`ssmpc.closed_loop.loop`). ``d`` is
chosen by the held-out open-loop prediction error of the forced runs, the same procedure for every
model kind.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel, delay_inputs

__all__ = ["MAX_INPUT_DELAY", "delay_inputs", "fit_with_input_delay", "select_input_delay"]

#: The longest dead time the search widens to (samples; 0.3 s at the tracker's 40 Hz).
MAX_INPUT_DELAY = 12




def fit_with_input_delay(
    model: SurrogateModel,
    decays: Sequence[Trajectory],
    forced: Sequence[Trajectory],
    steps: int,
) -> SurrogateModel:
    """Fit ``model`` with its forced runs' inputs delayed by ``steps`` samples; records the delay."""
    return model.fit(list(decays), list(forced), input_delay=int(steps))


def select_input_delay(
    make_model: Callable[[], SurrogateModel],
    decays: Sequence[Trajectory],
    forced: Sequence[Trajectory],
    candidates: Sequence[int] = (0, 1, 2, 3),
    horizon: float | None = 1.0,
    max_delay: int = MAX_INPUT_DELAY,
) -> tuple[SurrogateModel, dict[str, Any]]:
    """Choose the dead time by held-out forced-run prediction, then refit on all data.

    The search widens by one sample at a time while the best score sits at the longest delay
    tried (up to ``max_delay`` samples), so a design whose dead time is longer than the initial
    ``candidates`` is not cut off at their edge.

    The forced runs are split in two halves (every other run); each candidate is fitted on one
    half and scored on the other (open loop, restarted every ``horizon`` s), and the reverse.
    Returns the model refitted on everything with the best delay and a report of the scores.
    Hyper-parameters the model class lists in ``delay_coupled_parameters`` are searched anew for
    every candidate delay; the others are fixed at their values chosen on all data.
    """
    from ssmpc.models.prediction import prediction_errors

    forced = list(forced)
    if len(forced) < 2:
        raise ValueError(f"choosing an input delay needs at least 2 forced runs; received {len(forced)}")
    folds = [(forced[0::2], forced[1::2]), (forced[1::2], forced[0::2])]
    # Hyper-parameter searches are done once (on all data, no delay) and held fixed while the
    # delays are compared; the final model is searched again at the chosen delay.
    first = make_model().fit(list(decays), forced)
    config = first.fitted_config()
    # ... except those that can stand in for a dead time (an SSM's input lag): chosen again per
    # delay, or the lag chosen at zero delay absorbs the dead time and the delay is never picked
    requested = first.get_config()
    for name in getattr(type(first), "delay_coupled_parameters", ()):
        config[name] = requested[name]
    def score(steps: int) -> float:
        errors = []
        for train, test in folds:
            try:
                model = fit_with_input_delay(type(first)(**config), decays, train, int(steps))
                predicted = [model.predict(t, horizon=horizon) for t in test]
                errors.append(prediction_errors(test, predicted)["mean_error_mm"])
            except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                errors.append(float("inf"))
        return float(np.mean(errors))

    if not candidates or any(not isinstance(c, int | np.integer) or c < 0 for c in candidates):
        raise ValueError(f"`candidates` must be integers >= 0; received {list(candidates)!r}")
    scores = {int(steps): score(int(steps)) for steps in candidates}
    best = min(scores, key=lambda d: scores[d])
    while best == max(scores) and best < max_delay and np.isfinite(scores[best]):
        scores[best + 1] = score(best + 1)  # the optimum sits at the edge: look one sample further
        best = min(scores, key=lambda d: scores[d])
    model = fit_with_input_delay(make_model(), decays, forced, best)
    return model, {"input_delay": best, "scores_mm": scores, "horizon_s": horizon}


def fit_model(
    kind: str,
    decays: Sequence[Trajectory],
    forced: Sequence[Trajectory],
    config: dict[str, Any] | None = None,
    input_delay: int | str = "auto",
) -> tuple[SurrogateModel, dict[str, Any]]:
    """Fit a surrogate of ``kind`` the way every controller's model is fitted.

    ``config=None`` uses the shared hyper-parameters :data:`ssmpc.models.defaults.FIT_DEFAULTS`
    (those of the reproduce); a mapping is used as it is (``{}``: the class defaults).
    ``input_delay="auto"`` chooses the dead time by :func:`select_input_delay` (needs two or more
    forced runs; without forced runs the delay is 0); an integer fixes it.
    """
    from ssmpc.models.defaults import fit_defaults
    from ssmpc.models.io import model_class

    cls = model_class(kind)
    config = fit_defaults(kind) if config is None else dict(config)
    if input_delay == "auto":
        if len(forced) >= 2:
            return select_input_delay(lambda: cls(**config), decays, forced)
        input_delay = 0
    if not (isinstance(input_delay, int) and not isinstance(input_delay, bool) and input_delay >= 0):
        raise ValueError(f"`input_delay` must be 'auto' or an integer >= 0; received {input_delay!r}")
    model = fit_with_input_delay(cls(**config), decays, forced, input_delay)
    return model, {"input_delay": input_delay, "scores_mm": {}, "horizon_s": None}
