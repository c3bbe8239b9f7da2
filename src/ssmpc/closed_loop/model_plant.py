"""A plant simulated by a surrogate model: for testing controllers without MuJoCo or hardware."""

from __future__ import annotations

import numpy as np

from ssmpc.models.base import SurrogateModel
from ssmpc.models.discretization import discretize

__all__ = ["ModelPlant"]


class ModelPlant:
    """The :class:`~ssmpc.closed_loop.loop.Plant` interface on top of a fitted surrogate.

    ``input_delay`` samples of dead time between a command and its effect; ``noise_mm`` white
    measurement noise (seeded by :meth:`reset`). The initial state is ``x0`` (default: the state of
    the rest measurement ``rest_measurement`` if given, else the zero state).
    """

    def __init__(
        self,
        model: SurrogateModel,
        dt: float,
        input_lower: np.ndarray,
        input_upper: np.ndarray,
        x0: np.ndarray | None = None,
        input_delay: int = 0,
        noise_mm: float = 0.0,
    ) -> None:
        model._check_fitted()
        if not (isinstance(input_delay, int) and input_delay >= 0):
            raise ValueError(f"`input_delay` must be an integer >= 0; received {input_delay!r}")
        if not (np.isfinite(noise_mm) and noise_mm >= 0):
            raise ValueError(f"`noise_mm` must be a number >= 0; received {noise_mm!r}")
        self.model = model
        self.sample_period = float(dt)
        self.measurement_names = tuple(model.measurement_names_)
        self.input_names = tuple(model.input_names_)
        self.input_lower = np.asarray(input_lower, float)
        self.input_upper = np.asarray(input_upper, float)
        self.input_delay = input_delay
        self.noise_mm = float(noise_mm)
        self._x0 = np.zeros(model.n_state_) if x0 is None else np.asarray(x0, float)
        step_dt = dt if model.time_domain == "continuous" else model.dt_
        self._discrete = discretize(model, step_dt)
        self.reset()

    def reset(self, seed: int | None = None) -> np.ndarray:
        self._rng = np.random.default_rng(seed)
        self.x = self._x0.copy()
        rest = np.clip(
            np.asarray(self.model.input_rest_, float),
            self.input_lower,
            self.input_upper,
        )
        self._pending = [rest] * self.input_delay
        self.time = 0.0
        return self._measure()

    def _measure(self) -> np.ndarray:
        z = self.model.decode(self.x)
        return z + self.noise_mm * self._rng.standard_normal(z.shape) if self.noise_mm else z

    def true_measurement(self) -> np.ndarray:
        return self.model.decode(self.x)

    def step(self, command: np.ndarray) -> np.ndarray:
        command = np.asarray(command, float)
        if command.shape != self.input_lower.shape or not np.all(np.isfinite(command)):
            raise ValueError(f"command must be {self.input_lower.shape[0]} finite values; received {command}")
        if np.any(command < self.input_lower - 1e-9) or np.any(command > self.input_upper + 1e-9):
            raise ValueError(
                f"command {command.tolist()} outside "
                f"[{self.input_lower.tolist()}, {self.input_upper.tolist()}]"
            )
        self._pending.append(command)
        self.x = self._discrete.step(self.x, self._pending.pop(0))
        self.time += self.sample_period
        return self._measure()
