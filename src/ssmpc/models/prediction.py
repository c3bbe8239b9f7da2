"""Open-loop prediction of trajectories and the error metrics used throughout ssmpc."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from ssmpc.datasets.trajectory import TIP_CHANNELS, Trajectory

if TYPE_CHECKING:
    from ssmpc.models.base import SurrogateModel

__all__ = [
    "check_predictable",
    "predict_trajectory",
    "prediction_errors",
    "nmte_percent",
    "training_fit_warning",
    "TRAINING_NMTE_WARNING_PERCENT",
]

#: ``ssmpc fit`` warns when a model predicts its own training forced runs open loop with a larger
#: NMTE than this (percent). Good testbed fits are near 3 %, the real data's about 10 %; a fit on
#: decays that include a hold phase (the failure this catches) was above 60 %.
TRAINING_NMTE_WARNING_PERCENT = 25.0


def check_predictable(model: SurrogateModel, trajectory: Trajectory) -> None:
    """Raise ValueError unless the fitted ``model`` can predict ``trajectory``: its channels and
    inputs, more than ``n_history_`` samples, uniform sampling (at ``dt_`` for a discrete-time model)."""
    model._check_fitted()
    if tuple(trajectory.measurement_names) != tuple(model.measurement_names_):
        raise ValueError(
            f"trajectory channels must match the model's {list(model.measurement_names_)}; "
            f"received {list(trajectory.measurement_names)}"
        )
    if model.n_input_ and trajectory.inputs is not None and trajectory.n_inputs != model.n_input_:
        raise ValueError(
            f"trajectory must have the model's {model.n_input_} inputs {list(model.input_names_)}; "
            f"received {trajectory.n_inputs}"
        )
    h = model.n_history_
    if trajectory.n_samples <= max(h, 1):
        raise ValueError(
            f"trajectory needs more than {max(h, 1)} samples to predict; received {trajectory.n_samples}"
        )
    if not trajectory.is_uniform():
        raise ValueError(
            f"prediction needs uniformly sampled data; {trajectory!r} is not (resample it first)"
        )
    dt = trajectory.sample_period
    if model.time_domain == "discrete" and abs(dt - model.dt_) > 0.01 * model.dt_:
        raise ValueError(
            f"trajectory sample period must be the {model.kind} model's {model.dt_:.6g} s (a discrete-time "
            f"model steps at a fixed period); received {dt:.6g} s (resample it first)"
        )


def predict_trajectory(
    model: SurrogateModel,
    trajectory: Trajectory,
    horizon: float | None = None,
    encode: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> Trajectory:
    """See :meth:`SurrogateModel.predict`. ``encode(k, window)`` (optional) gives the state at a
    (re)start at sample ``k`` instead of ``model.encode(window)`` (a model whose state holds input
    dynamics encodes the inputs applied before ``k``)."""
    from ssmpc.models.discretization import discretize

    check_predictable(model, trajectory)
    h = model.n_history_
    dt = trajectory.sample_period
    step = discretize(model, dt) if model.time_domain == "continuous" else discretize(model, model.dt_)
    z = trajectory.measurements
    if trajectory.inputs is not None:
        inputs = trajectory.inputs
    else:  # a free decay without recorded inputs: hold the model's rest input
        rest = np.asarray(model.input_rest_, dtype=float)
        inputs = np.broadcast_to(rest, (trajectory.n_samples, model.n_input_))
    restart = trajectory.n_samples if horizon is None else max(1, int(round(horizon / dt)))
    predicted = np.array(z, dtype=float)
    x = None
    due = True
    for k in range(h - 1, trajectory.n_samples):
        due = due or (k - (h - 1)) % restart == 0
        window = z[k - h + 1 : k + 1]
        if due and (x is None or np.all(np.isfinite(window))):
            # a restart that falls on a dropped frame waits for the next complete window
            if not np.all(np.isfinite(window)):
                continue
            x = model.encode(window) if encode is None else encode(k, window)
            due = False
        else:
            assert x is not None  # the first window always encodes (due starts True)
            x = step.step(x, inputs[k - 1])
        predicted[k] = model.decode(x)
    return trajectory.replace(
        measurements=predicted, metadata=dict(trajectory.metadata, predicted_by=model.kind)
    )


def nmte_percent(measured: np.ndarray, predicted: np.ndarray) -> float:
    """Normalised mean trajectory error: mean_k ||y_k - yhat_k|| / max_k ||y_k||, in percent."""
    scale = np.max(np.linalg.norm(measured, axis=1))
    if scale == 0:
        raise ValueError("NMTE is undefined for a trajectory that is zero everywhere")
    return float(100.0 * np.mean(np.linalg.norm(measured - predicted, axis=1)) / scale)


def prediction_errors(
    measured: Sequence[Trajectory], predicted: Sequence[Trajectory], skip: int = 0
) -> dict[str, float]:
    """Tip-position errors over several trajectories (samples pooled).

    ``mean_error_mm``: mean Euclidean tip error; ``rmse_mm``: root mean square of the Euclidean
    tip error; ``nmte_percent``: NMTE of the tip, averaged over trajectories (relative to each
    trajectory's equilibrium-centred amplitude); ``n_samples``.
    """
    errors, nmtes = [], []
    for y, yhat in zip(measured, predicted, strict=True):
        tip, tip_hat = y.channels(TIP_CHANNELS)[skip:], yhat.channels(TIP_CHANNELS)[skip:]
        keep = np.all(np.isfinite(tip), axis=1)
        tip, tip_hat = tip[keep], tip_hat[keep]
        errors.append(np.linalg.norm(tip - tip_hat, axis=1))
        centre = tip[-1] if y.metadata.get("kind") == "decay" else np.mean(tip, axis=0)
        nmtes.append(nmte_percent(tip - centre, tip_hat - centre))
    pooled = np.concatenate(errors)
    return {
        "mean_error_mm": float(np.mean(pooled)),
        "rmse_mm": float(np.sqrt(np.mean(pooled**2))),
        "nmte_percent": float(np.mean(nmtes)),
        "n_samples": int(pooled.size),
    }


def training_fit_warning(
    model: SurrogateModel, forced: Sequence[Trajectory], threshold: float = TRAINING_NMTE_WARNING_PERCENT
) -> tuple[dict[str, float] | None, str | None]:
    """The model's open-loop errors on its own training forced runs, and a warning (None: none)
    when their NMTE exceeds ``threshold`` percent or the prediction diverges."""
    if not forced:
        return None, None
    try:
        predicted = [model.predict(t) for t in forced]
        errors = prediction_errors(forced, predicted, skip=model.n_history_)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as error:
        return None, f"the model cannot predict its own training forced runs ({error}); do not track with it"
    if not np.isfinite(errors["nmte_percent"]) or errors["nmte_percent"] > threshold:
        return errors, (
            f"the model predicts its own training forced runs at NMTE {errors['nmte_percent']:.1f} % "
            f"(mean tip error {errors['mean_error_mm']:.2f} mm), above the {threshold:g} % a usable fit "
            "stays under: check the data (decays that start at their release, inputs that are the "
            "applied commands) before tracking with it"
        )
    return errors, None
