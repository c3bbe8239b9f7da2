"""Input dead time, the same for every surrogate.

A tracker that reports 30 ms late and lead screws that lag the command make the measured tip
answer a tension command a few samples late. A polynomial or linear model without memory of past
inputs cannot represent a dead time, so it is added outside the model: the model is fitted on
forced runs whose inputs are shifted by ``d`` samples (the input applied at sample ``k`` is taken
to act from ``k + d``: ``model.fit(..., input_delay=d)``), ``input_delay_`` records it,
predictions shift their inputs the same way, and the closed loop predicts the state ``d`` samples
ahead with the inputs already sent before it plans (see :mod:`ssmpc.closed_loop.loop`). ``d`` is
chosen by the held-out open-loop prediction error of the forced runs, the same procedure for every
model kind. The shared input path (:class:`ssmpc.models.input_path.InputPathModel`) adds a lag,
chosen together with the dead time, and optionally |u| features and creep filters
(:func:`select_input_path`). :func:`fit_model` fits every kind by this procedure, on the kind's
default input path (the SSM behind the full shared path) unless told otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ssmpc.datasets.trajectory import Trajectory
from ssmpc.models.base import SurrogateModel, delay_inputs
from ssmpc.models.path_inputs import (
    CREEP_GRID,
    check_creep_time_constants,
    check_input_features,
    choose_input_features,
    creep_label,
    input_scale,
    rest_input,
)

__all__ = [
    "CREEP_PARSIMONY",
    "INPUT_LAG_GRID",
    "INPUT_PATHS",
    "MAX_INPUT_DELAY",
    "PATH_OPTIONS",
    "check_path_options",
    "delay_inputs",
    "fit_model",
    "fit_with_input_delay",
    "parsimonious_choice",
    "run_halves",
    "select_input_delay",
    "select_input_path",
]

#: The longest dead time the search widens to (samples; 0.3 s at the tracker's 40 Hz).
MAX_INPUT_DELAY = 12
#: Lag time constants (s) the shared input path compares (0: no lag).
INPUT_LAG_GRID = (0.0, 0.025, 0.05, 0.1, 0.15)
#: ``fit_model``'s input paths: the kind's own (the dead time only) or the shared one
#: (:class:`ssmpc.models.input_path.InputPathModel`: dead time and lag chosen together, optionally
#: |u| features and creep filters). Which one a kind takes by default:
#: :data:`ssmpc.models.defaults.INPUT_PATH_DEFAULTS`.
INPUT_PATHS = ("own", "shared")
#: The creep set's parsimony margin: the smallest set whose held-out score is within this fraction
#: of the best wins (:func:`parsimonious_choice`).
CREEP_PARSIMONY = 0.05
#: ``fit_model``'s ``path_options`` (the shared path's |u| features and creep filters): their names
#: and defaults (the path without them). ``creep_time_constants`` is a set of time constants (s) or
#: ``"cv"``: the set chosen from ``creep_grid`` by held-out prediction.
PATH_OPTIONS: dict[str, Any] = {
    "input_features": "linear",
    "creep_time_constants": (),
    "creep_grid": CREEP_GRID,
}


def _folds(forced: list[Trajectory]) -> list[tuple[list[Trajectory], list[Trajectory]]]:
    if len(forced) < 2:
        raise ValueError(
            "choosing the input delay by held-out prediction needs at least 2 forced runs; "
            f"received {len(forced)}"
        )
    return [(forced[0::2], forced[1::2]), (forced[1::2], forced[0::2])]


def run_halves(run: Trajectory) -> list[tuple[list[Trajectory], list[Trajectory]]]:
    """The two folds of a single forced run: fit on its first half and predict the second, and the
    reverse."""
    n = run.n_samples // 2
    first, second = run.slice(0, n), run.slice(n)
    return [([first], [second]), ([second], [first])]


def _path_folds(forced: list[Trajectory]) -> list[tuple[list[Trajectory], list[Trajectory]]]:
    """The shared path's folds: every other run, or the halves of a single run."""
    if not forced:
        raise ValueError(
            "choosing the shared input path by held-out prediction needs at least 1 forced run; received 0"
        )
    return run_halves(forced[0]) if len(forced) == 1 else _folds(forced)


def _fold_score(
    make: Callable[[], SurrogateModel],
    decays: Sequence[Trajectory],
    folds: Sequence[tuple[Sequence[Trajectory], Sequence[Trajectory]]],
    steps: int,
    horizon: float | None,
) -> float:
    """Mean over the folds of the held-out tip error (mm); inf for a fold whose fit fails."""
    from ssmpc.models.prediction import prediction_errors

    errors = []
    for train, test in folds:
        try:
            model = fit_with_input_delay(make(), decays, train, int(steps))
            with np.errstate(over="ignore", invalid="ignore"):  # a diverging candidate scores inf
                predicted = [model.predict(t, horizon=horizon) for t in test]
                errors.append(prediction_errors(list(test), predicted)["mean_error_mm"])
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            errors.append(float("inf"))
    return float(np.mean(errors))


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
    The model's own hyper-parameter searches are done once (on all data, no delay) and held fixed
    while the delays are compared; the final model is searched again at the chosen delay.
    """
    forced = list(forced)
    folds = _folds(forced)
    first = make_model().fit(list(decays), forced)
    config = first.fitted_config()

    def score(steps: int) -> float:
        return _fold_score(lambda: type(first)(**config), decays, folds, steps, horizon)

    if not candidates or any(not isinstance(c, int | np.integer) or c < 0 for c in candidates):
        raise ValueError(f"`candidates` must be integers >= 0; received {list(candidates)!r}")
    scores = {int(steps): score(int(steps)) for steps in candidates}
    best = min(scores, key=lambda d: scores[d])
    while best == max(scores) and best < max_delay and np.isfinite(scores[best]):
        scores[best + 1] = score(best + 1)  # the optimum sits at the edge: look one sample further
        best = min(scores, key=lambda d: scores[d])
    model = fit_with_input_delay(make_model(), decays, forced, best)
    return model, {"input_delay": best, "scores_mm": scores, "horizon_s": horizon}


def _check_candidates(candidates: Sequence[int]) -> None:
    if not candidates or any(
        isinstance(c, bool) or not isinstance(c, int | np.integer) or c < 0 for c in candidates
    ):
        raise ValueError(f"`candidates` must be integers >= 0; received {list(candidates)!r}")


def parsimonious_choice(
    sets: Sequence[Sequence[float]], scores: Sequence[float], margin: float = CREEP_PARSIMONY
) -> int:
    """Index of the smallest set whose score is within ``margin`` of the best (among those, the
    lowest score); non-finite scores count as inf, and the first set wins when none is finite.

    The scores are held-out ones (with one training run the folds are its two halves), which do not
    favour larger sets; an in-sample score would, and would need a much wider margin.
    """
    if len(sets) != len(scores) or not sets:
        raise ValueError(
            f"`sets` and `scores` must be as long and not empty; received {len(sets)} and {len(scores)}"
        )
    costs = [float(c) if np.isfinite(c) else np.inf for c in scores]
    best = min(costs)
    if not np.isfinite(best):
        return 0
    near = [i for i, cost in enumerate(costs) if cost <= (1.0 + margin) * best]
    return min(near, key=lambda i: (len(sets[i]), costs[i]))


def _check_grid(grid: Any) -> tuple[tuple[float, ...], ...]:
    if isinstance(grid, str) or not isinstance(grid, Sequence) or len(grid) == 0:
        raise ValueError(f"`creep_grid` must hold at least one set of time constants (s); received {grid!r}")
    return tuple(check_creep_time_constants(taus, "creep_grid") for taus in grid)


def select_input_path(
    kind: str,
    config: dict[str, Any],
    decays: Sequence[Trajectory],
    forced: Sequence[Trajectory],
    lags: Sequence[float] = INPUT_LAG_GRID,
    candidates: Sequence[int] = (0, 1, 2, 3),
    horizon: float | None = 1.0,
    max_delay: int = MAX_INPUT_DELAY,
    folds: Sequence[tuple[Sequence[Trajectory], Sequence[Trajectory]]] | None = None,
    input_features: str = "linear",
    creep_grid: Sequence[Sequence[float]] = ((),),
) -> tuple[SurrogateModel, dict[str, Any]]:
    """The shared input path: dead time and lag chosen **together** by held-out forced-run
    prediction, then the input features and the creep filters.

    Every pair (dead time ``d`` in ``candidates``, lag ``tau`` in ``lags``) is scored with the folds
    and scoring of :func:`select_input_delay` (``folds`` replaces its every-other-run split; with a
    single forced run the default folds are its halves, :func:`run_halves`); the dead time widens by
    one sample while the best pair sits at the longest one tried (up to ``max_delay``). The model of
    ``kind`` (``config``; its own searches done once on all data and held fixed, as there) is
    wrapped in :class:`~ssmpc.models.input_path.InputPathModel`; the best pair is refitted on
    everything.
    A whole-sample dead time followed by a first-order lag approximates a dead time that is not a
    whole number of samples (the lag's phase at low frequency is that of a delay of ``tau``).

    At the chosen pair, ``input_features`` (``"auto"``: the signed-inputs rule, no fitting) and then
    the creep set: every set of ``creep_grid`` is scored the same way and the smallest within 5 % of
    the best wins (:func:`parsimonious_choice`); a single set is taken as it is. Options the inner
    kind cannot take (CC: no virtual inputs) are left out when a rule or the score chooses them
    (``"auto"`` features fall back to linear, creep sets score inf) and reported under
    ``unavailable``; requested explicitly (``"abs"``, a single non-empty creep set) they are an error.
    The defaults (linear features, no creep) are the lag-only path.

    Returns the model and a report (``input_delay``, ``input_lag``, ``scores_mm`` keyed
    ``"d=<samples>,tau=<s>"``, ``input_features``, ``creep_time_constants``, ``creep_scores_mm``
    keyed like ``"(0.5, 3)"`` (empty for a single set), ``unavailable`` (option -> reason, when
    any), ``horizon_s``, ``input_path``).
    """
    from ssmpc.models.input_path import InputPathModel, check_lag

    try:
        lags = tuple(check_lag(t) for t in lags)
    except ValueError as error:
        raise ValueError(f"`lags`: {error}") from None
    if not lags:
        raise ValueError("`lags` must hold at least one lag time constant; received none")
    _check_candidates(candidates)
    check_input_features(input_features)
    grid = _check_grid(creep_grid)
    forced = list(forced)
    folds = _path_folds(forced) if folds is None else list(folds)
    inner = InputPathModel(kind, dict(config)).fit(list(decays), forced).inner_
    fixed = inner.fitted_config()
    scores: dict[tuple[int, float], float] = {}

    def add(steps: int) -> None:
        for tau in lags:
            make = lambda tau=tau: InputPathModel(kind, fixed, tau)  # noqa: E731
            scores[(steps, tau)] = _fold_score(make, decays, folds, steps, horizon)

    for steps in candidates:
        add(int(steps))
    best = min(scores, key=lambda p: scores[p])
    while best[0] == max(d for d, _ in scores) and best[0] < max_delay and np.isfinite(scores[best]):
        add(best[0] + 1)  # the optimum sits at the longest dead time: look one sample further
        best = min(scores, key=lambda p: scores[p])
    steps, tau = best
    extras = _path_extras(
        kind, fixed, decays, forced, folds, best, horizon, input_features, grid, scores[best]
    )
    features, taus = extras["input_features"], tuple(extras["creep_time_constants"])
    model = fit_with_input_delay(
        InputPathModel(kind, dict(config), tau, features, taus), decays, forced, steps
    )
    return model, {
        "input_path": "shared",
        "input_delay": steps,
        "input_lag": tau,
        "scores_mm": {f"d={d},tau={t:g}": v for (d, t), v in sorted(scores.items())},
        **extras,
        "horizon_s": horizon,
    }


def _path_extras(
    kind: str,
    fixed: dict[str, Any],
    decays: Sequence[Trajectory],
    forced: list[Trajectory],
    folds: Sequence[tuple[Sequence[Trajectory], Sequence[Trajectory]]],
    best: tuple[int, float],
    horizon: float | None,
    requested: str,
    grid: tuple[tuple[float, ...], ...],
    best_score: float,
) -> dict[str, Any]:
    """The features (by the rule) and the creep set (by the held-out score) at the chosen dead time
    and lag ``best`` (whose lag-only score is ``best_score``)."""
    from ssmpc.models.input_path import InputPathModel, virtual_inputs_reason

    reason = virtual_inputs_reason(kind)
    if reason is not None:  # an explicit request the kind cannot take is an error, not a fallback
        if requested == "abs":
            raise ValueError(
                f"`input_features` must be 'linear' or 'auto' for inner kind {kind!r} ({reason}); "
                f"received {requested!r}"
            )
        if len(grid) == 1 and grid[0]:
            raise ValueError(
                f"`creep_time_constants` must be () or chosen by cross-validation for inner kind "
                f"{kind!r} ({reason}); received {list(grid[0])!r}"
            )
    unavailable: dict[str, str] = {}
    rest = rest_input(decays, forced[0].n_inputs if forced else 0)
    features = choose_input_features(requested, forced, rest, input_scale(forced, rest))
    if features != "linear" and reason is not None:
        unavailable["input_features"] = f"{features!r} (requested {requested!r}) for {kind}: {reason}"
        features = "linear"
    steps, tau = best
    scores: dict[tuple[float, ...], float] = {}
    for taus in grid:
        if taus and reason is not None:
            scores[taus] = float("inf")
            unavailable["creep_time_constants"] = f"{[list(t) for t in grid if t]} for {kind}: {reason}"
        elif len(grid) == 1:
            scores[taus] = float("nan")  # a single set is taken as it is: not scored
        elif not taus and features == "linear":
            scores[taus] = best_score  # the lag-only path, scored above
        else:
            make = lambda taus=taus: InputPathModel(kind, fixed, tau, features, taus)  # noqa: E731
            scores[taus] = _fold_score(make, decays, folds, steps, horizon)
    if len(grid) == 1:
        chosen = () if np.isinf(scores[grid[0]]) else grid[0]
    else:
        chosen = grid[parsimonious_choice(grid, [scores[t] for t in grid])]
    report: dict[str, Any] = {
        "input_features": features,
        "creep_time_constants": list(chosen),
        "creep_scores_mm": {} if len(grid) == 1 else {creep_label(t): scores[t] for t in grid},
    }
    if unavailable:
        report["unavailable"] = unavailable
    return report


def check_path_options(options: Mapping[str, Any] | None) -> tuple[str, tuple[tuple[float, ...], ...]]:
    """(input features, candidate creep sets) from ``fit_model``'s ``path_options`` (see
    :data:`PATH_OPTIONS`), or a ValueError naming the option."""
    options = {} if options is None else options
    if not isinstance(options, Mapping):
        raise ValueError(f"`path_options` must be a mapping of {list(PATH_OPTIONS)}; received {options!r}")
    unknown = sorted(set(options) - set(PATH_OPTIONS))
    if unknown:
        raise ValueError(
            f"`path_options` keys must be among {list(PATH_OPTIONS)}; received unknown {unknown}"
        )
    features = check_input_features(options.get("input_features", "linear"))
    creep = options.get("creep_time_constants", ())
    if isinstance(creep, str):
        if creep != "cv":
            raise ValueError(
                "`creep_time_constants` must be 'cv' or a sequence of time constants (s) > 0; "
                f"received {creep!r}"
            )
        return features, _check_grid(options.get("creep_grid", CREEP_GRID))
    if "creep_grid" in options:
        raise ValueError(
            f"`creep_grid` needs `creep_time_constants`='cv'; received creep_time_constants={creep!r}"
        )
    return features, (check_creep_time_constants(creep),)


def fit_model(
    kind: str,
    decays: Sequence[Trajectory],
    forced: Sequence[Trajectory],
    config: dict[str, Any] | None = None,
    input_delay: int | str = "auto",
    input_path: str | None = None,
    path_options: Mapping[str, Any] | None = None,
) -> tuple[SurrogateModel, dict[str, Any]]:
    """Fit a surrogate of ``kind`` the way every controller's model is fitted.

    ``config=None`` uses the shared hyper-parameters :data:`ssmpc.models.defaults.FIT_DEFAULTS`
    (those of the reproduce); a mapping is used as it is (``{}``: the class defaults).
    ``input_path=None`` takes the kind's default input path
    (:data:`ssmpc.models.defaults.INPUT_PATH_DEFAULTS`: the SSM behind the full shared path, the
    other kinds their own); ``path_options`` then update that path's options. Without forced runs
    there is no input path to choose: the default is then the kind's own.
    ``input_path="own"``: the kind's own input handling, the dead time only; ``input_delay="auto"``
    chooses it by :func:`select_input_delay` (needs two or more forced runs; with fewer the delay
    is 0); an integer fixes it.
    ``input_path="shared"`` wraps the model in the shared input path and chooses dead time and lag
    together (:func:`select_input_path`; an integer ``input_delay`` fixes the dead time and only the
    lag is chosen); needs a forced run (one run: its halves are the folds). ``path_options``
    (:data:`PATH_OPTIONS`, default none: the lag-only path): ``input_features`` (``"linear"``,
    ``"abs"``, ``"auto"``) and ``creep_time_constants`` (a set, or ``"cv"``: chosen from
    ``creep_grid``).

    Returns the model and a report: ``input_delay``, ``scores_mm``, ``horizon_s`` and, for the
    shared path, ``input_path`` and what :func:`select_input_path` chose.
    """
    from ssmpc.datasets.decays import free_decays
    from ssmpc.models.defaults import default_input_path, fit_defaults
    from ssmpc.models.io import model_class

    decays = free_decays(decays)  # a rig's decays from their release on (the hold is no free decay)
    resolved = ""
    if input_path is None:
        input_path, options = default_input_path(kind)
        resolved = f" (input_path=None: the default of {kind!r} is {input_path!r})"
        if input_path == "shared" and not forced:
            input_path, options = "own", {}  # nothing to choose the path on
            resolved = " (input_path=None without forced runs: nothing to choose the path on)"
        if path_options is not None:
            options |= dict(path_options)
        path_options = options
    if input_path not in INPUT_PATHS:
        raise ValueError(f"`input_path` must be one of {list(INPUT_PATHS)}; received {input_path!r}")
    features, grid = check_path_options(path_options)
    extended = features != "linear" or any(grid)
    if extended and input_path != "shared":
        raise ValueError(
            f"`path_options` with |u| features or creep filters need input_path='shared' and forced "
            f"runs; received input_path={input_path!r}{resolved}"
        )
    cls = model_class(kind)
    config = fit_defaults(kind) if config is None else dict(config)
    if input_path == "shared":
        if kind == "input_path":
            raise ValueError(f"`kind` must be the inner kind with input_path='shared'; received {kind!r}")
        selection: dict[str, Any] = {"input_features": features, "creep_grid": grid}
        if input_delay == "auto":
            return select_input_path(kind, config, decays, forced, **selection)
        if not (isinstance(input_delay, int) and not isinstance(input_delay, bool) and input_delay >= 0):
            raise ValueError(f"`input_delay` must be 'auto' or an integer >= 0; received {input_delay!r}")
        fixed = (input_delay,)
        return select_input_path(
            kind, config, decays, forced, candidates=fixed, max_delay=input_delay, **selection
        )
    if input_delay == "auto":
        if len(forced) >= 2:
            return select_input_delay(lambda: cls(**config), decays, forced)
        input_delay = 0
    if not (isinstance(input_delay, int) and not isinstance(input_delay, bool) and input_delay >= 0):
        raise ValueError(f"`input_delay` must be 'auto' or an integer >= 0; received {input_delay!r}")
    model = fit_with_input_delay(cls(**config), decays, forced, input_delay)
    return model, {"input_delay": input_delay, "scores_mm": {}, "horizon_s": None}
