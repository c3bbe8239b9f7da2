"""Where a recorded decay starts to be a free decay.

A decay recorded through a rig (:mod:`ssmpc.closed_loop.rig_collect`) holds a pull on the cables
first and then releases them, all in one record; its metadata ``released_at_s`` is the time of the
release on the record's clock. Only the part after it is a free decay: the hold is a forced step
response, and fitting the autonomous dynamics on it (or taking the rest input from it) gives a model
that cannot predict its own training runs. :func:`free_decay` cuts it off. Decays that start at their
release (the testbed's hand release, the real data: ``released_at_s`` <= the first sample, or no
such key) are returned as they are, so the cut is idempotent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ssmpc.datasets.trajectory import Trajectory

__all__ = ["free_decay", "free_decays", "MIN_FREE_SAMPLES"]

#: A decay must keep at least this many samples after its release.
MIN_FREE_SAMPLES = 5


def free_decay(trajectory: Trajectory, where: str = "decay") -> Trajectory:
    """``trajectory`` from its release on (see the module notes)."""
    released = trajectory.metadata.get("released_at_s")
    if released is None:
        return trajectory
    if isinstance(released, bool) or not isinstance(released, int | float) or not math.isfinite(released):
        raise ValueError(
            f"`{where}` metadata `released_at_s` must be a finite number of seconds; received {released!r}"
        )
    if trajectory.n_samples == 0 or released <= trajectory.time[0] + 1e-9:
        return trajectory
    start = int(np.searchsorted(trajectory.time, float(released) - 1e-9))
    if trajectory.n_samples - start < MIN_FREE_SAMPLES:
        raise ValueError(
            f"`{where}` is released at {released:g} s (`released_at_s`) but holds only "
            f"{trajectory.n_samples - start} samples after it; expected at least {MIN_FREE_SAMPLES}"
        )
    cut = trajectory.slice(start)
    return cut.replace(metadata=dict(trajectory.metadata, hold_samples_dropped=start))


def free_decays(decays: Sequence[Trajectory]) -> list[Trajectory]:
    """:func:`free_decay` of each (a sequence of anything else is returned as a list, unchecked)."""
    return [free_decay(t, f"decays[{i}]") if isinstance(t, Trajectory) else t for i, t in enumerate(decays)]
