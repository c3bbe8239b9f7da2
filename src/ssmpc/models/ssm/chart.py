"""The SVD chart: leading singular directions of the embedded decay snapshots.

Reduced coordinates are ``x = V^T (y_embedded - offset)``, where ``offset`` is the embedded
equilibrium (so the equilibrium is ``x = 0``) and the columns of ``V`` are the leading ``n``
right singular vectors of the (offset-removed) snapshot matrix.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SVDChart", "n_from_singular_values"]


def n_from_singular_values(singular_values: np.ndarray, energy: float) -> int:
    """Smallest ``n`` whose leading singular values hold ``energy`` of the sum of their squares."""
    if not (0.0 < energy <= 1.0):
        raise ValueError(f"`energy` must be in (0, 1]; received {energy!r}")
    s2 = np.asarray(singular_values, dtype=float) ** 2
    if s2.size == 0 or s2.sum() == 0:
        raise ValueError("the snapshots are zero everywhere; no chart can be chosen")
    cumulative = np.cumsum(s2) / s2.sum()
    return int(np.searchsorted(cumulative, energy - 1e-12) + 1)


class SVDChart:
    """Linear chart from the SVD of snapshots (rows are embedded samples).

    Parameters
    ----------
    n_state : number of modes kept; ``None`` chooses it from ``energy``.
    energy : fraction of the squared singular values kept when ``n_state`` is None.
    """

    def __init__(self, n_state: int | None = 3, energy: float = 0.99) -> None:
        self.n_state = n_state
        self.energy = energy

    def fit(self, snapshots: np.ndarray, offset: np.ndarray) -> SVDChart:
        snapshots = np.asarray(snapshots, dtype=float)
        offset = np.asarray(offset, dtype=float)
        centred = snapshots - offset
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        n = self.n_state if self.n_state is not None else n_from_singular_values(s, self.energy)
        if not (isinstance(n, int | np.integer) and 1 <= n <= vt.shape[0]):
            raise ValueError(
                f"`n_state` must be an integer in [1, {vt.shape[0]}] (the embedding dimension); "
                f"received {n!r}"
            )
        basis = vt[:n].T.copy()
        # fix the sign of each direction so fits are reproducible (largest entry positive)
        signs = np.sign(basis[np.argmax(np.abs(basis), axis=0), np.arange(n)])
        self.basis_ = basis * signs
        self.offset_ = offset
        self.singular_values_ = s
        self.n_state_ = int(n)
        return self

    def transform(self, embedded: np.ndarray) -> np.ndarray:
        return (np.asarray(embedded, dtype=float) - self.offset_) @ self.basis_
