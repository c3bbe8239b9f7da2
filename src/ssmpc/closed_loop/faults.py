"""Fault injection for the closed loop: a faulty plant and a failing controller (tests, benchmarks).

* :class:`FaultyPlant` wraps any :class:`~ssmpc.closed_loop.loop.Plant`: it blanks measurements
  (NaN rows, as the tracker reports a lost frame) in given time windows, delays measurements by a
  random extra latency (holding older frames) and clamps the applied commands to a narrower range
  (actuator saturation).
* :class:`FailingController` wraps an :class:`~ssmpc.control.MPCController` and reports a failed
  solve with non-finite inputs at given steps.

Both are transparent without faults: a run through them is identical to one without them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ssmpc.control.controller import ControlStep
from ssmpc.control.sqp import SolveStatus

__all__ = ["FaultyPlant", "FailingController"]


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"`{name}` must be a finite number; received {value!r}")
    return float(value)


class FaultyPlant:
    """A plant whose sensor drops and delays frames and whose actuators saturate.

    Parameters
    ----------
    plant : the plant to wrap (its other attributes, e.g. ``true_measurement``, pass through).
    dropouts : ``(start_s, duration_s)`` windows of plant time in which every measurement is a
        NaN row. The measurement returned by :meth:`reset` is never blanked.
    latency_jitter_s : each measurement is delayed by a random extra 0..``latency_jitter_s``
        (whole sample periods, uniform); a delayed step returns an older frame, never one older
        than the frame returned before (frames do not go back in time).
    seed : seed of the jitter (re-seeded by :meth:`reset` with ``seed`` when given there).
    saturation : ``(low, high)`` (N, a number or one per input): the applied command is clamped
        to this range, narrower than the plant's bounds that the controller sees.

    Counters (reset by :meth:`reset`): ``dropped_``, ``delayed_``, ``saturated_`` (steps).
    """

    def __init__(
        self,
        plant: Any,
        dropouts: Sequence[tuple[float, float]] = (),
        latency_jitter_s: float = 0.0,
        seed: int = 0,
        saturation: tuple[Any, Any] | None = None,
    ) -> None:
        self.plant = plant
        self.dropouts = dropouts
        self.latency_jitter_s = latency_jitter_s
        self.seed = seed
        self.saturation = saturation
        self._validate()
        self.reset_counters()

    # the Plant interface
    @property
    def measurement_names(self) -> tuple[str, ...]:
        return tuple(self.plant.measurement_names)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(self.plant.input_names)

    @property
    def input_lower(self) -> np.ndarray:
        return np.asarray(self.plant.input_lower, float)

    @property
    def input_upper(self) -> np.ndarray:
        return np.asarray(self.plant.input_upper, float)

    @property
    def sample_period(self) -> float:
        return float(self.plant.sample_period)

    def __getattr__(self, name: str) -> Any:
        # only called for attributes not found on the wrapper: true_measurement, latency_s, ...
        if name == "plant":
            raise AttributeError(name)
        return getattr(self.plant, name)

    def _validate(self) -> None:
        windows = []
        for i, window in enumerate(self.dropouts):
            if not (isinstance(window, list | tuple) and len(window) == 2):
                raise ValueError(f"`dropouts[{i}]` must be a pair (start_s, duration_s); received {window!r}")
            start, duration = (
                _number(f"dropouts[{i}] start_s", window[0]),
                _number(f"dropouts[{i}] duration_s", window[1]),
            )
            if start < 0 or duration < 0:
                raise ValueError(
                    f"`dropouts[{i}]` must have start_s >= 0 and duration_s >= 0; received {window!r}"
                )
            windows.append((start, duration))
        self._windows = tuple(windows)
        jitter = _number("latency_jitter_s", self.latency_jitter_s)
        if jitter < 0:
            raise ValueError(f"`latency_jitter_s` must be >= 0; received {self.latency_jitter_s!r}")
        self._jitter_steps = int(math.floor(jitter / self.sample_period + 1e-9))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"`seed` must be an integer; received {self.seed!r}")
        self._low = self._high = None
        if self.saturation is not None:
            if not (isinstance(self.saturation, list | tuple) and len(self.saturation) == 2):
                raise ValueError(
                    f"`saturation` must be None or a pair (low, high); received {self.saturation!r}"
                )
            shape = self.input_lower.shape
            try:
                low = np.broadcast_to(np.asarray(self.saturation[0], float), shape).copy()
                high = np.broadcast_to(np.asarray(self.saturation[1], float), shape).copy()
            except ValueError as error:
                raise ValueError(
                    f"`saturation` must hold numbers or {shape[0]} values per bound; "
                    f"received {self.saturation!r}"
                ) from error
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
                raise ValueError(
                    f"`saturation` must be finite with low <= high; received {self.saturation!r}"
                )
            # the applied command must stay within the plant's own bounds too
            self._low = np.clip(low, self.input_lower, self.input_upper)
            self._high = np.clip(high, self.input_lower, self.input_upper)

    def reset_counters(self) -> None:
        self.dropped_ = self.delayed_ = self.saturated_ = 0

    def reset(self, seed: int | None = None) -> np.ndarray:
        z = np.asarray(self.plant.reset(seed=seed), float)
        self._rng = np.random.default_rng(self.seed if seed is None else [self.seed, seed])
        self._frames: list[np.ndarray] = [z]
        self._returned = 0  # index in _frames of the frame returned last
        self._steps = 0
        self.reset_counters()
        return z

    def _blanked(self, time: float) -> bool:
        eps = 1e-9 * self.sample_period
        return any(start - eps <= time < start + duration - eps for start, duration in self._windows)

    def step(self, command: np.ndarray) -> np.ndarray:
        """Apply ``command`` (clamped by the saturation); the measurement, delayed or blanked."""
        command = np.asarray(command, float)
        if self._low is not None:
            clamped = np.clip(command, self._low, self._high)
            self.saturated_ += int(np.any(clamped != command))
            command = clamped
        z = np.asarray(self.plant.step(command), float)
        self._steps += 1
        self._frames.append(z)
        newest = len(self._frames) - 1
        index = newest
        if self._jitter_steps:
            extra = int(self._rng.integers(0, self._jitter_steps + 1))
            index = max(newest - extra, self._returned)
            keep = self._jitter_steps + 1
            if len(self._frames) > 2 * keep:  # bounded memory in long runs
                drop = len(self._frames) - keep
                self._frames = self._frames[drop:]
                newest, index, self._returned = newest - drop, index - drop, self._returned - drop
        else:
            self._frames = self._frames[-1:]
            newest = index = self._returned = 0
        self.delayed_ += int(index != newest)
        self._returned = index
        if self._blanked(self._steps * self.sample_period):
            self.dropped_ += 1
            return np.full_like(z, np.nan)
        return self._frames[index].copy()


class FailingController:
    """An MPC controller that fails at given steps (every :meth:`step` call since construction).

    At a failing step the wrapped controller still solves (its warm start stays as it was), but
    the returned :class:`~ssmpc.control.ControlStep` has status ``status`` and NaN inputs and plan;
    with ``raises`` set (an exception instance, e.g. ``numpy.linalg.LinAlgError("singular")``) the
    step raises it instead, like a numerical failure inside the solver.
    Every other attribute passes through to the wrapped controller; :meth:`reset` resets the
    wrapped controller but not the step count (the loop resets after a non-finite plan).
    """

    def __init__(
        self,
        controller: Any,
        fail_steps: Iterable[int],
        status: SolveStatus = SolveStatus.QP_FAILED,
        raises: BaseException | None = None,
    ) -> None:
        steps = list(fail_steps)
        if not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in steps):
            raise ValueError(f"`fail_steps` must be integers >= 0; received {steps!r}")
        if not isinstance(status, SolveStatus) or status.ok:
            raise ValueError(f"`status` must be a failed SolveStatus; received {status!r}")
        self.controller = controller
        self.fail_steps = frozenset(steps)
        if raises is not None and not isinstance(raises, Exception):
            raise ValueError(f"`raises` must be an exception instance or None; received {raises!r}")
        self.status = status
        self.raises = raises
        self.step_ = 0
        self.failures_ = 0

    def __getattr__(self, name: str) -> Any:
        if name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    def reset(self) -> None:
        self.controller.reset()

    def step(self, x0: np.ndarray, x_ref_horizon: np.ndarray) -> ControlStep:
        result = self.controller.step(x0, x_ref_horizon)
        k = self.step_
        self.step_ += 1
        if k not in self.fail_steps:
            return result
        self.failures_ += 1
        if self.raises is not None:
            raise self.raises
        failed = dataclasses.replace(
            result.result, u=np.full_like(result.result.u, np.nan), status=self.status
        )
        return ControlStep(u=np.full_like(result.u, np.nan), status=self.status, result=failed)
