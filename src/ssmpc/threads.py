"""One place that limits the BLAS/OpenMP thread pools (benchmarks time one core; reproduce tasks
give results that do not depend on how many tasks share the machine)."""

from __future__ import annotations

from typing import Any

__all__ = ["limit_blas_threads"]


def limit_blas_threads(threads: int = 1) -> Any:
    """Limit every BLAS/OpenMP pool to ``threads`` now; the returned limiter, used as a context
    manager, restores the previous limits on exit."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(threads)
