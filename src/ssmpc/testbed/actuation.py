"""Cable actuation: lead-screw tension loop (first-order lag + rate limit) and load cells."""

from __future__ import annotations

import math

import numpy as np

from ssmpc.testbed.design import Actuation

__all__ = ["LeadScrewActuation", "INPUT_NAMES"]

#: Plant inputs, N: the four cables in opposed pairs.
INPUT_NAMES = ("tension_y_pos", "tension_y_neg", "tension_z_pos", "tension_z_neg")


class LeadScrewActuation:
    """Tension loop of the four lead-screw stages.

    The applied tension follows the command through a first-order lag (``lag_s``) and a rate
    limit (``rate_limit_n_per_s``) and stays within [pretension, max]. Load cells read the
    applied tension with white noise (``load_cell_noise_n``).
    """

    def __init__(self, config: Actuation, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.lower = np.full(4, config.pretension_n)
        self.upper = np.full(4, config.max_tension_n)
        self.tension = self.lower.copy()
        self._duration = -1.0
        self._alpha = self._limit = 0.0
        self._powers: np.ndarray | None = None

    def reset(self, tension: np.ndarray | None = None) -> None:
        self.tension = self.lower.copy() if tension is None else np.clip(tension, self.lower, self.upper)

    def advance(self, command: np.ndarray, duration: float) -> np.ndarray:
        """Advance the loop by ``duration`` s towards ``command``; returns the applied tension."""
        if duration != self._duration:
            lag = self.config.lag_s
            self._alpha = 1.0 if lag <= 0 else 1.0 - math.exp(-duration / lag)
            self._limit = self.config.rate_limit_n_per_s * duration
            self._duration = duration
            self._powers = None
        change = np.minimum(np.maximum(self._alpha * (command - self.tension), -self._limit), self._limit)
        self.tension = np.minimum(np.maximum(self.tension + change, self.lower), self.upper)
        return self.tension

    def advance_many(self, command: np.ndarray, duration: float, count: int) -> np.ndarray:
        """``count`` successive :meth:`advance` calls of ``duration`` s each; returns the (count, 4)
        applied tensions.

        While the rate limit is not reached and the command is within the tension range (the
        usual case), the lag has the closed form ``T_k = c - (1 - alpha)^k (c - T_0)`` (equal to
        the recursion to rounding, one vectorised expression); otherwise it steps :meth:`advance`.
        """
        if duration != self._duration:
            self.advance(self.tension, duration)  # sets the lag factor and rate limit; no change
        command = np.asarray(command, dtype=float)
        gap = command - self.tension
        if (
            np.abs(gap).max() * self._alpha <= self._limit
            and (command >= self.lower).all()
            and (command <= self.upper).all()
        ):
            if self._powers is None or self._powers.shape[0] != count:
                self._powers = (1.0 - self._alpha) ** np.arange(1, count + 1)[:, None]
            rows = command - self._powers * gap
            self.tension = rows[-1].copy()
            return rows
        return np.array([self.advance(command, duration).copy() for _ in range(count)])

    def read_load_cells(self) -> np.ndarray:
        """Load-cell reading (N) of the applied tension, with noise."""
        noise = self.config.load_cell_noise_n
        return self.tension + (self.rng.normal(0.0, noise, 4) if noise > 0 else 0.0)
