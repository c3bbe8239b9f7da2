"""The closed loop: plant -> sensor -> encoder -> MPC -> actuators, at the tracker rate.

``u = controller.step(x_estimate, x_reference_horizon)``; ``measurement = plant.step(u)``.
Every step is logged (measurement, true tip, reference, state estimate, command, applied tension,
solve time, status) as one :class:`~ssmpc.datasets.Trajectory` whose measurement channels are named
``meas:<ch>``, ``true:<ch>``, ``ref:<ch>``, ``x<i>``, ``applied:<input>``, ``solve_ms`` (the
feedback phase, from the frame to the command), ``prepare_ms`` (the RTI's preparation after it),
``status``,
``dropped`` (and ``disturbance:<ch>`` with an offset-free estimator); its inputs are the commanded
tensions. The state estimate comes from the model's encoder on the raw window by default or from
an estimator of :mod:`ssmpc.closed_loop.estimation` (``TrackingSettings.estimator``).

Faults are survived, and counted in the metrics, without changing a run that has none:

* a dropped frame (a non-finite measurement row): the state is predicted with the model and the
  commands sent (the EKF skips its correction; the encoder's window is filled with the decoded
  prediction, so it re-synchronises as soon as frames return), for at most ``max_predict_s``;
  beyond that the last state is held (``dropped_frames``, ``predicted_frames``);
* a failed solve (status not ok, a non-finite input, or a numerical exception raised by the
  controller): the previous plan shifted by one step is applied, and once it has run out a safe
  hold at the rest tension (``fallbacks``);
* a step whose feedback and preparation together exceed the sample period (``deadline_misses``);
* every command is clipped into the plant's bounds before it is sent (``bound_violations``
  counts the solver outputs that needed it).
"""

from __future__ import annotations

import dataclasses
import time as _time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ssmpc.closed_loop.estimation import ModelObserver, StateEstimator, reference_shift_matrix
from ssmpc.closed_loop.settings import TrackingSettings, build_controller
from ssmpc.control import MPCController
from ssmpc.control.sqp import SolveStatus
from ssmpc.datasets.trajectory import TIP_CHANNELS, Trajectory
from ssmpc.models.base import SurrogateModel

#: Solver status -> the integer logged in the ``status`` channel.
STATUS_CODES = {status: code for code, status in enumerate(SolveStatus)}

__all__ = [
    "STATUS_CODES",
    "Plant",
    "ClosedLoopResult",
    "run_closed_loop",
    "reference_states",
    "track",
    "tracking_metrics",
]

#: Commands remembered for encoders that estimate input-lag states (1 s at 40 Hz).
INPUT_HISTORY = 40

#: The longest run of dropped frames (s) bridged by predicting with the model (then: hold).
MAX_PREDICT_S = 0.5


class Plant(Protocol):
    """What the closed loop needs of a plant (the MuJoCo testbed or a real robot)."""

    measurement_names: tuple[str, ...]
    input_names: tuple[str, ...]
    input_lower: np.ndarray
    input_upper: np.ndarray
    sample_period: float

    def reset(self, seed: int | None = None) -> np.ndarray: ...

    def step(self, command: np.ndarray) -> np.ndarray: ...


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    """A closed-loop run: its log and the tracking figures."""

    log: Trajectory
    metrics: dict[str, float]


def reference_states(
    model: SurrogateModel, reference: Trajectory, sample_period: float, delay_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Reference measurements on the control grid, mapped to model states in advance.

    Returns ``(z_ref (samples, channels), x_ref (samples, n_state))``. For a periodic reference
    (``metadata['period_s']``) one period is returned, taken from the last full period of the record
    (the open-loop drive's transient has decayed there) and wrapped, so index ``k % samples`` is
    the reference at step ``k``. ``delay_s`` delays the reference by the tracker latency: a
    measurement taken now shows the tip ``delay_s`` ago, so the *measured* tip must follow the
    reference ``delay_s`` late for the *true* tip to be on time.
    """
    names = tuple(model.measurement_names_)
    z = reference.channels(names)
    period = reference.metadata.get("period_s")
    if period:
        period = float(period)
        n = max(2, int(round(period / sample_period)))
        start = max(reference.time[0], reference.time[-1] - period)
        times = start + np.arange(n) * sample_period - delay_s
        times = start + np.mod(times - start, period)
        z_grid = np.column_stack([np.interp(times, reference.time, column) for column in z.T])
        h = model.n_history_
        wrapped = np.vstack([z_grid[len(z_grid) - (h - 1) :], z_grid]) if h > 1 else z_grid
        x_ref = model.encode_sequence(wrapped)[h - 1 :]
        return z_grid, x_ref
    n = max(2, int(round(reference.duration / sample_period)) + 1)
    times = np.clip(reference.time[0] + np.arange(n) * sample_period - delay_s, reference.time[0], None)
    z_grid = np.column_stack([np.interp(times, reference.time, column) for column in z.T])
    return z_grid, model.encode_sequence(z_grid)


def tracking_metrics(tip: np.ndarray, reference_tip: np.ndarray, skip: int) -> dict[str, float]:
    """Mean / p95 / max Euclidean tip error after ``skip`` samples (dropped frames left out)."""
    error = np.linalg.norm(tip[skip:] - reference_tip[skip:], axis=1)
    error = error[np.isfinite(error)]
    if error.size == 0:
        return {"mean_error_mm": float("nan"), "p95_error_mm": float("nan"), "max_error_mm": float("nan")}
    return {
        "mean_error_mm": float(np.mean(error)),
        "p95_error_mm": float(np.percentile(error, 95)),
        "max_error_mm": float(np.max(error)),
    }


def run_closed_loop(
    plant: Plant,
    model: SurrogateModel,
    controller: MPCController,
    z_ref: np.ndarray,
    x_ref: np.ndarray,
    duration: float,
    seed: int = 0,
    true_measurement: Callable[[], np.ndarray] | None = None,
    z_ref_true: np.ndarray | None = None,
    progress: bool = False,
    metadata: dict[str, Any] | None = None,
    estimator: StateEstimator | None = None,
    max_predict_s: float = MAX_PREDICT_S,
    log_to: Callable[[tuple[str, ...], tuple[str, ...]], Any] | None = None,
) -> ClosedLoopResult:
    """Run the loop for ``duration`` seconds on a periodic reference given on the control grid.

    ``z_ref``/``x_ref`` (period samples, ...) are what the *measurement* should follow (see
    :func:`reference_states`); ``z_ref_true`` is what the *true* tip should follow (defaults to
    ``z_ref``). ``controller.step(x0, x_ref)`` gets the state estimate and ``horizon + 1``
    reference states. ``true_measurement`` (a simulated plant's noise-free tip points) gives the
    true tracking error; without it only the measured one is reported. ``estimator`` (None: the
    model's encoder on the raw window) estimates the state at each measurement, e.g. a
    :class:`~ssmpc.closed_loop.estimation.ModelObserver`; when it estimates an output
    disturbance ``d``, the reference states are shifted by ``-E d`` (offset-free tracking, see
    :func:`~ssmpc.closed_loop.estimation.reference_shift_matrix`). ``max_predict_s`` is the
    longest run of dropped frames bridged by predicting the state (see the module notes).
    ``log_to(measurement_names, input_names)``, when given, is called once before the first step
    and returns a writer (e.g. :class:`~ssmpc.datasets.IncrementalTrajectoryWriter`) whose
    ``append(time, row, command)`` gets every log row as it happens; the caller closes it.
    """
    if not (isinstance(max_predict_s, int | float) and np.isfinite(max_predict_s) and max_predict_s >= 0):
        raise ValueError(f"`max_predict_s` must be a finite number >= 0; received {max_predict_s!r}")
    if tuple(plant.measurement_names) != tuple(model.measurement_names_):
        raise ValueError(
            f"plant measurements {list(plant.measurement_names)} must match the model's "
            f"{list(model.measurement_names_)}"
        )
    if len(plant.input_names) != model.n_input_:
        raise ValueError(
            f"plant has {len(plant.input_names)} inputs {list(plant.input_names)}; the model expects "
            f"{model.n_input_} {list(model.input_names_)}"
        )
    dt = float(plant.sample_period)
    z_ref_true = z_ref if z_ref_true is None else z_ref_true
    period_samples = z_ref.shape[0]
    horizon = int(controller.problem.horizon)
    steps = int(round(duration / dt))
    tip_index = [model.measurement_names_.index(c) for c in TIP_CHANNELS]
    lower, upper = np.asarray(plant.input_lower, float), np.asarray(plant.input_upper, float)

    z = plant.reset(seed=seed)
    if not np.all(np.isfinite(np.asarray(z, float))):
        raise ValueError(f"the plant's first measurement (at reset) must be finite; received {z}")
    window = np.repeat(np.asarray(z, float)[None], model.n_history_, axis=0)
    u = np.clip(np.asarray(model.input_rest_, float), lower, upper)
    # Dead time: the last `delay` commands have been sent but do not show in the measurement yet.
    delay = int(model.input_delay_)
    input_history = np.repeat(u[None], INPUT_HISTORY + delay, axis=0)
    # the model's memory states (e.g. the shared input path's creep filters, time constants of
    # seconds or more) are carried forward one effective input at a time: the remembered second of
    # commands is too short
    memory = model.memory_states(input_history[:INPUT_HISTORY]) if model.n_memory_ else None

    discrete = controller.problem.discrete
    controller.reset()
    if estimator is not None:
        estimator.reset(window, input_history[:INPUT_HISTORY])
    # offset-free: the reference states move by -E d with the estimated output disturbance d
    has_disturbance = getattr(estimator, "disturbance_", None) is not None
    shift = reference_shift_matrix(model, z_ref) if has_disturbance else None
    log_d = np.zeros((steps, len(model.measurement_names_))) if shift is not None else None

    n_ch, n_x, n_u = len(model.measurement_names_), model.n_state_, model.n_input_
    # allocated (and touched) up front: a long run's memory does not grow with its log
    log_meas = np.full((steps, n_ch), np.nan)
    log_true = np.full((steps, n_ch), np.nan)
    log_ref = np.full((steps, n_ch), np.nan)
    log_ref_true = np.full((steps, n_ch), np.nan)
    log_x = np.full((steps, n_x), np.nan)
    log_u = np.full((steps, n_u), np.nan)
    log_applied = np.full((steps, n_u), np.nan)
    log_solve = np.full(steps, np.nan)
    log_prepare = np.zeros(steps)
    # a plant that waits for its next frame in real time runs the RTI's preparation while it waits
    # (a controller without a preparation phase, e.g. a user's own, simply has none)
    prepare = getattr(controller, "prepare", None)
    idle_on_plant = bool(getattr(plant, "runs_idle_work", False)) and prepare is not None
    if idle_on_plant:
        plant.idle_work = prepare
    log_status = np.full(steps, np.nan)
    log_dropped = np.zeros(steps)
    names = (
        [f"meas:{c}" for c in model.measurement_names_]
        + [f"true:{c}" for c in model.measurement_names_]
        + [f"ref:{c}" for c in model.measurement_names_]
        + [f"ref_meas:{c}" for c in model.measurement_names_]
        + [f"x{i}" for i in range(n_x)]
        + [f"applied:{c}" for c in plant.input_names]
        + ["solve_ms", "prepare_ms", "status", "dropped"]
        + ([f"disturbance:{c}" for c in model.measurement_names_] if log_d is not None else [])
    )
    writer = log_to(tuple(names), tuple(plant.input_names)) if log_to is not None else None
    violations = 0
    # fault handling: predicted frames, the last good plan and how far it has been used
    max_predict = int(round(float(max_predict_s) / dt))
    predicted_frames = fallbacks = 0
    dropped_run = 0
    x_estimate: np.ndarray | None = None  # the state at the latest measurement (encoder path)
    plan: np.ndarray | None = None
    plan_age = 0
    u_hold = np.clip(np.asarray(controller.problem.u_rest, float), lower, upper)

    lag = 0  # slots a wall-clock runtime skipped (frames that came while the loop was busy)
    log_time = np.arange(steps) * dt
    iterator: Any = range(steps)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="closed loop", unit="step", leave=False)
    done = steps  # controller steps taken: fewer when a wall-clock runtime skipped slots
    for k in iterator:
        if k + lag >= steps:  # the run lasts `duration` of plant time, skipped slots included
            done = k
            break
        z = np.asarray(z, float)
        if np.all(np.isfinite(z)):
            window = np.vstack([window[1:], z])
            dropped_run = 0
        else:
            log_dropped[k] = 1.0  # hold the last valid window (or predict, below)
            dropped_run += 1
        predict = dropped_run > 0 and dropped_run <= max_predict and k > 0
        if estimator is None:
            if predict and x_estimate is not None:
                # predict over the lost period with the command acting on it, and keep the
                # window consistent with the prediction so that returning frames re-synchronise
                x = discrete.step(x_estimate, input_history[INPUT_HISTORY - 1])
                window = np.vstack([window[1:], np.asarray(model.decode(x), float)])
            elif dropped_run > 0 and x_estimate is not None:
                x = x_estimate  # too long without frames: hold the last estimate
            else:
                x = model.encode_with_memory(window, input_history[:INPUT_HISTORY], memory)
            x_estimate = x
        elif k == 0:
            x = estimator.state_
        else:
            x = estimator.update(window, input_history, z)  # predicts only on a dropped frame
        predicted_frames += int(predict)
        for pending in input_history[INPUT_HISTORY:]:
            x = discrete.step(x, pending)  # predict over the dead time with the inputs already sent
        index = (k + lag + delay + np.arange(horizon + 1)) % period_samples
        started = _time.perf_counter()
        targets = x_ref[index]
        if shift is not None:
            d = estimator.disturbance_
            targets = targets - shift @ d
            log_d[k] = d
        try:
            result = controller.step(x, targets)
            status, u, u_plan = result.status, np.asarray(result.u, float), np.asarray(result.u_plan, float)
        except (np.linalg.LinAlgError, ArithmeticError, ValueError):
            # a numerical failure inside the solver (e.g. a non-finite state from a diverging
            # estimate) is one more failed solve: fall back, never stop the loop
            status, u, u_plan = (
                SolveStatus.NONFINITE,
                np.full(len(lower), np.nan),
                np.full((1, len(lower)), np.nan),
            )
        solve = _time.perf_counter() - started
        if status.ok and np.all(np.isfinite(u)):
            plan, plan_age = u_plan, 0
        else:
            # failed solve: the previous plan shifted by one more step, then a safe hold
            fallbacks += 1
            plan_age += 1
            u = plan[plan_age] if plan is not None and plan_age < len(plan) else u_hold
            u = np.where(np.isfinite(u), u, u_hold)
            if not np.all(np.isfinite(u_plan)):
                # never warm-start from a non-finite plan (the run itself goes on)
                getattr(controller, "reset_warm_start", controller.reset)()
        if np.any(u < lower - 1e-9) or np.any(u > upper + 1e-9) or not np.all(np.isfinite(u)):
            violations += 1
            u = np.clip(np.nan_to_num(u, nan=float(lower[0])), lower, upper)
        log_meas[k], log_x[k], log_u[k] = z, x, u
        phase = (k + lag) % period_samples
        log_ref[k], log_ref_true[k] = z_ref[phase], z_ref_true[phase]
        log_time[k] = (k + lag) * dt
        log_solve[k] = 1e3 * solve
        log_status[k] = float(STATUS_CODES[status])
        if true_measurement is not None:
            log_true[k] = true_measurement()
        z = plant.step(u)
        # what the actuators received (a rig's safety layer may have limited the request): the
        # input history and the log take it
        received = getattr(plant, "applied_command", None)
        if received is not None:
            u = np.asarray(received, float)
            log_u[k] = u
        # a wall-clock runtime that fell behind hands over the frames it skipped, oldest first:
        # the previous command was held over them; the window and the estimator take them in order
        for skipped in getattr(plant, "skipped_measurements", ()):
            if k + lag + 1 >= steps:
                break  # slots past the run's duration: not part of it
            lag += 1
            input_history = np.vstack([input_history[1:], input_history[-1]])
            if memory is not None:
                memory = model.memory_states(input_history[INPUT_HISTORY - 1 : INPUT_HISTORY], initial=memory)
            if np.all(np.isfinite(skipped)):
                window = np.vstack([window[1:], skipped])
            if estimator is not None:
                estimator.update(window, input_history, skipped)
        # the RTI's preparation phase, after the command is sent and before the next measurement:
        # the next step() is then only the feedback phase (MPCController.prepare; solve_ms excludes it)
        if idle_on_plant:  # the plant ran it between sending u and its next frame
            log_prepare[k] = 1e3 * float(plant.last_idle_s)
        else:
            started = _time.perf_counter()
            if prepare is not None:
                prepare()
            log_prepare[k] = 1e3 * (_time.perf_counter() - started)
        input_history = np.vstack([input_history[1:], u])
        if memory is not None:  # the command that has just taken effect (after the dead time)
            memory = model.memory_states(input_history[INPUT_HISTORY - 1 : INPUT_HISTORY], initial=memory)
        applied = getattr(plant, "applied_tensions", None)
        if applied is not None:
            log_applied[k] = applied
        if writer is not None:
            row = [log_meas[k], log_true[k], log_ref_true[k], log_ref[k], log_x[k], log_applied[k]]
            row += [log_solve[k : k + 1], log_prepare[k : k + 1], log_status[k : k + 1]]
            row += [log_dropped[k : k + 1]]
            writer.append(log_time[k], np.concatenate(row + ([log_d[k]] if log_d is not None else [])), u)

    if idle_on_plant:
        plant.idle_work = None  # this controller's work ends with its run
    if done < steps:  # the rows of the steps taken
        log_meas, log_true, log_ref, log_ref_true = (
            a[:done] for a in (log_meas, log_true, log_ref, log_ref_true)
        )
        log_x, log_u, log_applied, log_solve = (a[:done] for a in (log_x, log_u, log_applied, log_solve))
        log_prepare, log_status, log_dropped, log_time = (
            a[:done] for a in (log_prepare, log_status, log_dropped, log_time)
        )
        log_d = None if log_d is None else log_d[:done]
    # the first period of plant time (fewer rows when a wall-clock runtime skipped slots)
    skip = int(np.sum(log_time < period_samples * dt)) if steps > 2 * period_samples else 0
    measured_tip = log_meas[:, tip_index]
    true_tip = log_true[:, tip_index] if true_measurement is not None else measured_tip
    metrics = tracking_metrics(true_tip, log_ref_true[:, tip_index], skip)
    metrics["measured_mean_error_mm"] = tracking_metrics(measured_tip, log_ref[:, tip_index], skip)[
        "mean_error_mm"
    ]
    metrics |= {
        "solve_ms_median": float(np.median(log_solve)),
        "solve_ms_p99": float(np.percentile(log_solve, 99)),
        "prepare_ms_median": float(np.median(log_prepare)),
        "prepare_ms_p99": float(np.percentile(log_prepare, 99)),
        # both phases share the sample period: the feedback after a frame, the preparation after
        # the command, before the next frame
        "deadline_misses": int(np.sum(log_solve + log_prepare > 1e3 * dt)),
        "bound_violations": int(violations),
        # after the first period: the share of steps with a command at a bound it does not rest at
        # (the cables pulled as hard as allowed; a slack cable at its pretension floor is at rest)
        "saturated_fraction": _saturated_fraction(log_u[skip:], lower, upper, u_hold),
        "dropped_frames": int(log_dropped.sum()),
        "predicted_frames": int(predicted_frames),
        "fallbacks": int(fallbacks),
        "steps": done,
        "skipped_slots": int(lag),
        "skipped_samples": skip,
    }
    log = Trajectory(
        time=log_time,
        measurements=np.column_stack(
            [log_meas, log_true, log_ref_true, log_ref, log_x, log_applied]
            + [log_solve, log_prepare, log_status, log_dropped]
            + ([log_d] if log_d is not None else [])
        ),
        inputs=log_u,
        measurement_names=tuple(names),
        input_names=tuple(plant.input_names),
        metadata={"kind": "closed_loop", "seed": seed, "model": model.kind, "metrics": metrics}
        | dict(metadata or {}),
    )
    return ClosedLoopResult(log=log, metrics=metrics)


def track(
    plant: Plant,
    model: SurrogateModel,
    reference: Trajectory,
    settings: TrackingSettings | None = None,
    duration: float | None = None,
    seed: int = 0,
    latency_s: float | None = None,
    progress: bool = False,
    log_to: Callable[[tuple[str, ...], tuple[str, ...]], Any] | None = None,
    make_controller: Callable[..., Any] | None = None,
    max_predict_s: float = MAX_PREDICT_S,
) -> ClosedLoopResult:
    """Build the MPC of ``model`` with ``settings`` and track ``reference`` on ``plant``.

    ``make_controller(model, settings, dt, u_min, u_max, x_ref, x_rest, latency_s)`` replaces
    :func:`build_controller` (e.g. the laser-spot task's :func:`ssmpc.spot.task.spot_controller_factory`).

    ``latency_s`` is the tracker latency the reference is delayed by (``None``: the plant's
    ``latency_s`` attribute, or 0); ``settings.compensate_latency=False`` disables it.
    ``duration`` defaults to three periods of the reference; ``log_to`` streams the log rows and
    ``max_predict_s`` bounds the dropped frames bridged by the model (see :func:`run_closed_loop`).
    """
    settings = settings or TrackingSettings()
    dt = float(plant.sample_period)
    if latency_s is None:
        latency_s = float(getattr(plant, "latency_s", 0.0))
    delay = latency_s if settings.compensate_latency else 0.0
    z_ref_true, _ = reference_states(model, reference, dt, 0.0)
    z_ref, x_ref = reference_states(model, reference, dt, delay)
    period = float(reference.metadata.get("period_s") or reference.duration)
    duration = 3.0 * period if duration is None else float(duration)
    z0 = plant.reset(seed=seed)
    x_rest = model.encode(np.repeat(np.asarray(z0, float)[None], model.n_history_, axis=0))
    bounds = plant.input_lower, plant.input_upper
    if make_controller is None:
        controller = build_controller(model, settings, dt, *bounds, x_ref, x_rest)
    else:
        controller = make_controller(model, settings, dt, *bounds, x_ref, x_rest, delay)
    true_measurement = getattr(plant, "true_measurement", None)
    estimator = None
    if settings.estimator == "ekf":
        estimator = ModelObserver(
            model,
            controller.problem.discrete,
            scale=np.std(x_ref, axis=0),
            measurement_noise_mm=settings.measurement_noise_mm,
            process_noise=settings.process_noise,
            disturbance=settings.disturbance,
            disturbance_noise_mm=settings.disturbance_noise_mm,
        )
        if hasattr(controller, "attach_estimator"):  # e.g. the spot MPC reads the disturbance estimate
            controller.attach_estimator(estimator)
    return run_closed_loop(
        plant,
        model,
        controller,
        z_ref,
        x_ref,
        duration,
        seed=seed,
        true_measurement=true_measurement,
        z_ref_true=z_ref_true,
        progress=progress,
        estimator=estimator,
        log_to=log_to,
        max_predict_s=max_predict_s,
        metadata={
            "reference": reference.metadata.get("name", ""),
            "settings": settings.to_dict(),
            "latency_compensation_s": delay,
        },
    )


def _saturated_fraction(
    commands: np.ndarray, lower: np.ndarray, upper: np.ndarray, rest: np.ndarray
) -> float:
    """Share of the rows of ``commands`` (steps, m) with an input within 1e-4 of its range of a bound
    that ``rest`` is not at (antagonistic cables rest at their lower bound: being there is no
    saturation)."""
    if commands.shape[0] == 0:
        return float("nan")
    tol = 1e-4 * np.maximum(upper - lower, 1e-12)
    high = (commands >= upper - tol) & (rest < upper - tol)
    low = (commands <= lower + tol) & (rest > lower + tol)
    return float(np.mean(np.any(high | low, axis=1)))
