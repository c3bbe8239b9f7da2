"""Opt-in real-time scheduling (Linux ``SCHED_FIFO``) for the loop and the SIL server.

A wall-clock loop on a shared or loaded computer is delayed by whatever else runs; the authors'
rig ran under a real-time scheduler. ``realtime_priority(p)`` (p in 1..99; 0 = off) puts the
calling thread, and the threads it starts afterwards, in ``SCHED_FIFO`` at priority ``p`` and
restores the previous policy on exit. Without the permission (``CAP_SYS_NICE``) or on another OS it
warns and runs at the normal priority. The kernel's real-time throttling (95 % by default)
keeps a runaway loop from freezing the machine.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["realtime_priority", "check_priority"]


def check_priority(priority: object, field: str = "realtime_priority") -> int:
    """``priority`` as an int in 0..99 (0: off), or a clear error naming ``field``."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        raise ValueError(f"`{field}` must be an integer in 0..99 (0: off); received {priority!r}")
    return priority


@contextmanager
def realtime_priority(priority: int) -> Iterator[bool]:
    """SCHED_FIFO at ``priority`` inside the block (see the module notes); yields whether it applied."""
    priority = check_priority(priority)
    if priority == 0 or not hasattr(os, "sched_setscheduler"):
        yield False
        return
    previous = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as error:
        warnings.warn(f"running without real-time priority ({error})", RuntimeWarning, stacklevel=3)
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, previous[0], previous[1])
