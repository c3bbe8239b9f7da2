"""Polynomial features with a precomputed exponent table (fast, batched, with Jacobians).

Monomials of degrees ``min_degree..max_degree`` of ``n`` variables, ordered by degree then
lexicographically. Evaluation builds a table of powers once per call and multiplies the
columns selected by the exponent table: no Python loop over samples.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

__all__ = ["PolynomialFeatures", "exponent_table"]


def exponent_table(n_variables: int, max_degree: int, min_degree: int = 1) -> np.ndarray:
    """(features, n_variables) integer exponents of all monomials of the given degrees."""
    if n_variables < 1:
        raise ValueError(f"`n_variables` must be >= 1; received {n_variables}")
    if not (0 <= min_degree <= max_degree):
        raise ValueError(
            f"degrees must satisfy 0 <= min_degree <= max_degree; received {min_degree}, {max_degree}"
        )
    rows = []
    for degree in range(min_degree, max_degree + 1):
        for combo in itertools.combinations_with_replacement(range(n_variables), degree):
            row = np.zeros(n_variables, dtype=int)
            for i in combo:
                row[i] += 1
            rows.append(row)
    rows.sort(key=lambda r: (int(r.sum()), tuple(-r)))
    return np.array(rows, dtype=int).reshape(-1, n_variables)


class PolynomialFeatures:
    """Monomials of ``x`` (..., n) of degrees ``min_degree..max_degree`` -> (..., features)."""

    def __init__(self, n_variables: int, max_degree: int, min_degree: int = 1) -> None:
        self.n_variables = int(n_variables)
        self.max_degree = int(max_degree)
        self.min_degree = int(min_degree)
        self.exponents = exponent_table(self.n_variables, self.max_degree, self.min_degree)
        self._columns = np.arange(self.n_variables)[None, :]
        # for the Jacobian: exponent of variable i in d(monomial)/d(x_j), and the factor
        eye = np.eye(self.n_variables, dtype=int)
        self._d_exponents = np.maximum(self.exponents[:, None, :] - eye[None], 0)  # (F, n_j, n_i)
        self._d_factor = self.exponents.astype(float)  # (F, n_j)

    @property
    def n_features(self) -> int:
        return int(self.exponents.shape[0])

    def _powers(self, x: np.ndarray) -> np.ndarray:
        """(..., n, max_degree + 1) table of x_i ** p."""
        powers = np.empty(x.shape + (self.max_degree + 1,))
        powers[..., 0] = 1.0
        for p in range(1, self.max_degree + 1):
            powers[..., p] = powers[..., p - 1] * x
        return powers

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        powers = self._powers(x)
        # powers[..., i, E[f, i]] -> (..., F, n), product over variables
        return np.prod(powers[..., self._columns, self.exponents], axis=-1)

    def transform_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features (..., F) and their derivatives (..., F, n)."""
        x = np.asarray(x, dtype=float)
        powers = self._powers(x)
        features = np.prod(powers[..., self._columns, self.exponents], axis=-1)
        cols = np.arange(self.n_variables)[None, None, :]
        d = np.prod(powers[..., cols, self._d_exponents], axis=-1) * self._d_factor
        return features, d

    def symbolic(self, x: Any) -> list[Any]:
        """Monomials of a CasADi column vector, as a list of scalar expressions."""
        out = []
        for row in self.exponents:
            term = 1
            for i, e in enumerate(row):
                if e:
                    term = term * x[i] ** int(e) if e > 1 else term * x[i]
            out.append(term)
        return out

    def names(self, variables: list[str] | None = None) -> list[str]:
        variables = variables or [f"x{i + 1}" for i in range(self.n_variables)]
        out = []
        for row in self.exponents:
            parts = [v if e == 1 else f"{v}^{e}" for v, e in zip(variables, row, strict=True) if e]
            out.append("*".join(parts) or "1")
        return out
