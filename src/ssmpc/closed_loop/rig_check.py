"""``ssmpc rig check``: what a rig delivers, measured before any experiment.

1. **Frames** (nothing is sent): for ``duration_s`` the tracker's frames are read; the frame rate
   from the tracker's frame numbers over the host's receive times, compared with the configured
   ``rig.sample_rate_hz`` (within ``RATE_TOLERANCE``); valid frames (a tool in view, quality
   within ``max_error_mm``), the quality figures, gaps in the frame numbers.
2. **Rest stillness**: the largest distance of the tip from its mean over those frames, against
   ``tracker.rest_still_mm``.
3. **What would be sent** for the lower bounds, the upper bounds and the safe command: the frames
   of an actuator that can show them (``frames_for``, e.g. the CAN payloads), else the commands;
   none of them is sent.
4. **Step test** (optional; the only part that moves the manipulator): through the safety layer,
   the safe command for 1 s, a step of ``step_fraction`` of the way to the upper bounds for 1 s,
   the safe command again. The dead time is the number of samples from the step's command to the
   first frame whose tip left the rest noise (5 standard deviations, at least ``MIN_RESPONSE_MM``)
   and a tenth of the way to its settled response (the step's last half second).

Each check is ``ok`` or ``failed`` with the figure that decided it; the result is a plain dict.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ssmpc.closed_loop.runtime import RigRuntime, RuntimePolicy, rig_safety, stopping
from ssmpc.hardware.safety import SafetyLimits, Watchdog, stop_on_signals

__all__ = ["check_rig", "RATE_TOLERANCE", "MIN_RESPONSE_MM"]

#: The measured frame rate must be within this fraction of the configured one.
RATE_TOLERANCE = 0.02
#: A step response must move the tip at least this far (mm) to count as one.
MIN_RESPONSE_MM = 0.05


def _tip(names: tuple[str, ...], rows: np.ndarray) -> np.ndarray:
    index = [names.index(c) for c in ("tip_x", "tip_y", "tip_z") if c in names]
    return rows[:, index] if index else rows


def check_rig(
    rig: Any,
    limits: SafetyLimits,
    sample_rate_hz: float,
    rest_still_mm: float,
    policy: RuntimePolicy | None = None,
    duration_s: float = 2.0,
    step_fraction: float | None = 0.25,
) -> dict[str, Any]:
    """Run the checks of the module notes on ``rig``; returns their figures and verdicts."""
    safety = rig_safety(rig, limits)
    runtime = RigRuntime(rig, safety, "wallclock", policy, laser_after_steps=None)
    names = tuple(runtime.measurement_names)
    checks: dict[str, Any] = {}
    reason = "rig check finished"
    try:
        with stop_on_signals(safety), Watchdog(safety), stopping(runtime):
            runtime.start()
            frames = _read_frames(rig.tracker, duration_s)
            checks["frames"] = _frame_check(frames, sample_rate_hz)
            checks["rest"] = _rest_check(frames, names, rest_still_mm)
            checks["would_send"] = _would_send(rig.actuator, limits)
            if step_fraction is not None:
                checks["step"] = _step_test(runtime, limits, names, step_fraction)
    except BaseException as error:
        reason = f"{type(error).__name__}: {error}"
        raise
    finally:
        runtime.stop(reason)
    checks["ok"] = all(c.get("ok", True) for c in checks.values() if isinstance(c, dict))
    checks["safety"] = safety.counts()
    return checks


def _read_frames(tracker: Any, duration_s: float) -> list[Any]:
    frames: list[Any] = []
    after, deadline = 0, time.monotonic() + duration_s
    while time.monotonic() < deadline:
        new = tracker.wait_frames(after, max(0.0, deadline - time.monotonic()))
        new = [f for f in new if f.frame_number > after]
        if new:
            frames += new
            after = new[-1].frame_number
    if len(frames) < 3:
        raise RuntimeError(
            f"the tracker gave {len(frames)} frames in {duration_s:g} s; is it streaming (and the tool "
            "in view)?"
        )
    return frames


def _frame_check(frames: list[Any], rate_hz: float) -> dict[str, Any]:
    numbers = np.array([f.frame_number for f in frames], float)
    host = np.array([f.host_time for f in frames])
    measured = (numbers[-1] - numbers[0]) / (host[-1] - host[0])
    valid = np.array([f.valid for f in frames])
    quality = np.array([f.quality for f in frames], float)
    quality = quality[np.isfinite(quality)]
    gaps = int(np.sum(np.diff(numbers) - 1))
    ok = abs(measured - rate_hz) <= RATE_TOLERANCE * rate_hz and bool(valid.mean() > 0.9)
    return {
        "ok": ok,
        "frames": len(frames),
        "rate_hz": float(measured),
        "configured_rate_hz": float(rate_hz),
        "valid_fraction": float(valid.mean()),
        "frame_number_gaps": gaps,
        "quality_median": float(np.median(quality)) if quality.size else None,
        "quality_max": float(np.max(quality)) if quality.size else None,
        "why": (
            ""
            if ok
            else f"rate {measured:.2f} Hz against {rate_hz:g} configured (within "
            f"{RATE_TOLERANCE:.0%}) and valid frames {valid.mean():.0%} (above 90 %)"
        ),
    }


def _rest_check(frames: list[Any], names: tuple[str, ...], still_mm: float) -> dict[str, Any]:
    rows = np.array([f.measurement for f in frames if f.valid])
    if rows.size == 0:
        return {"ok": False, "why": "no valid frame"}
    tip = _tip(names, rows)
    moved = float(np.max(np.linalg.norm(tip - tip.mean(axis=0), axis=1)))
    return {
        "ok": moved <= still_mm,
        "tip_mean_mm": tip.mean(axis=0).tolist(),
        "noise_mm": float(np.mean(np.std(tip, axis=0))),
        "largest_move_mm": moved,
        "rest_still_mm": still_mm,
        "why": "" if moved <= still_mm else f"the tip moved {moved:.2f} mm at rest (> {still_mm:g})",
    }


def _would_send(actuator: Any, limits: SafetyLimits) -> dict[str, Any]:
    describe = getattr(actuator, "frames_for", None)
    out: dict[str, Any] = {}
    for label, command in (("lower", limits.lower), ("upper", limits.upper), ("safe", limits.safe_command)):
        value = np.asarray(command, float)
        out[label] = describe(value) if describe is not None else [f"{v:g}" for v in value]
    return out


def _step_test(
    runtime: RigRuntime, limits: SafetyLimits, names: tuple[str, ...], fraction: float
) -> dict[str, Any]:
    dt = runtime.sample_period
    safe = np.asarray(limits.safe_command, float)
    target = safe + fraction * (np.asarray(limits.upper, float) - safe)
    runtime.reset()
    steps = int(round(1.0 / dt))
    rows = [runtime.step(safe) for _ in range(steps)]
    stepped = len(rows)
    rows += [runtime.step(target) for _ in range(steps)]
    rows += [runtime.step(safe) for _ in range(steps)]
    tip = _tip(names, np.array(rows))
    rest = tip[steps // 2 : stepped]
    rest = rest[np.all(np.isfinite(rest), axis=1)]
    centre, noise = rest.mean(axis=0), float(np.max(np.std(rest, axis=0)))
    distance = np.linalg.norm(tip[stepped:] - centre, axis=1)
    settled = float(np.nanmean(distance[steps // 2 : steps]))  # the step's last half second
    # the onset: out of the rest noise and a tenth of the way to the settled response
    threshold = max(5 * noise, MIN_RESPONSE_MM, 0.1 * settled)
    moved = np.flatnonzero(distance > threshold)
    # step() returns the frame after its command: row `stepped` is one sample after the step command
    dead = int(moved[0]) + 1 if moved.size else None
    return {
        "ok": dead is not None,
        "step_command": target.tolist(),
        "threshold_mm": threshold,
        "response_mm": settled,
        "dead_time_samples": dead,
        "latency_s": None if dead is None else dead * dt,
        "why": "" if dead is not None else f"the tip did not leave the rest noise ({threshold:.3f} mm)",
    }
