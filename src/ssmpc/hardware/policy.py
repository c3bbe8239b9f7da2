"""What a wall-clock runtime does on late, missing and repeated frames: a rig's runtime policy.

It is configuration (the ``[runtime]`` table of a rig's TOML file), used by
:class:`ssmpc.closed_loop.runtime.RigRuntime`.
"""

from __future__ import annotations

import dataclasses
import math

from ssmpc.hardware.realtime import check_priority

__all__ = ["RuntimePolicy"]


@dataclasses.dataclass(frozen=True)
class RuntimePolicy:
    """What the wall-clock runtime does on late, missing and repeated frames (see the module notes).

    ``frame_timeout`` (fraction of a period) past a frame's due time it counts as missing;
    ``max_gap_s`` without a valid frame -> safe stop; ``first_frame_s``: how long to wait for
    the first valid frame at the start; ``max_overruns``: overruns in a row before a safe stop;
    ``realtime_priority`` (1..99, 0 = off): run the loop under SCHED_FIFO
    (:mod:`ssmpc.hardware.realtime`).
    """

    frame_timeout: float = 0.5
    max_gap_s: float = 1.0
    first_frame_s: float = 5.0
    max_overruns: int = 8
    realtime_priority: int = 0

    def __post_init__(self) -> None:
        check_priority(self.realtime_priority)
        if (
            isinstance(self.max_overruns, bool)
            or not isinstance(self.max_overruns, int)
            or self.max_overruns < 0
        ):
            raise ValueError(f"`max_overruns` must be an integer >= 0; received {self.max_overruns!r}")
        for name in ("frame_timeout", "max_gap_s", "first_frame_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"`{name}` must be a positive number; received {value!r}")
