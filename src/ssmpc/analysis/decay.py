"""Free-decay analysis shared by simulated and real decays.

One decay is a tip trajectory after release. The transverse motion (the two bending directions)
is fitted by a damped sine with a common frequency and decay rate for both directions,

    d_j(t) = A_j exp(-zeta omega_n t) cos(omega_n sqrt(1 - zeta^2) t + phi_j) + c_j,

for the two transverse directions j, giving the first-mode natural frequency ``omega_n`` and the
damping ratio ``zeta`` (started from zero crossings and the spectrum; the best fit is kept).
The logarithmic decrement of successive peaks is a cross-check.
Settling time is the time for the fitted envelope to fall to ``settle_band`` (5 %) of the
initial deflection; the axial range is the peak-to-peak motion along the long axis (raw: the
axial motion is at twice the bending frequency, close to the 40 Hz tracker's resolution, so it
is not smoothed; tracker noise adds to it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ssmpc.datasets.trajectory import TIP_CHANNELS, Trajectory

__all__ = ["DecayAnalysis", "analyse_decay", "summarize_decays", "plot_decay"]


@dataclasses.dataclass(frozen=True)
class DecayAnalysis:
    """Figures measured from one free decay (Hz, s, mm, deg)."""

    first_mode_hz: float
    damping_ratio: float
    settling_time_s: float
    settling_time_measured_s: float
    axial_range_mm: float
    initial_deflection_mm: float
    direction_deg: float
    log_decrement_damping_ratio: float
    fit_rmse_mm: float
    duration_s: float

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def _frame(axial_direction: Sequence[float] | None) -> np.ndarray:
    """Rows: unit axial direction and two transverse directions (closest to world y, z)."""
    if axial_direction is None:
        return np.eye(3)
    axis = np.asarray(axial_direction, dtype=float)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
        raise ValueError(f"`axial_direction` must be a non-zero 3-vector; received {axial_direction!r}")
    axis = axis / np.linalg.norm(axis)
    e1 = np.array([0.0, 1.0, 0.0]) - axis[1] * axis
    e1 /= np.linalg.norm(e1)
    return np.vstack([axis, e1, np.cross(axis, e1)])


def _initial_frequencies(time: np.ndarray, signal: np.ndarray) -> list[float]:
    """Candidate angular frequencies (rad/s): from zero crossings and from the spectrum."""
    out = []
    centred = signal - np.median(signal[-max(3, signal.size // 5) :])
    crossings = np.flatnonzero(np.sign(centred[1:]) * np.sign(centred[:-1]) < 0)
    if crossings.size >= 2:
        # Interpolated crossing times; the early ones (large amplitude) are the reliable ones.
        t = time[crossings] - centred[crossings] * (time[crossings + 1] - time[crossings]) / (
            centred[crossings + 1] - centred[crossings]
        )
        out.append(math.pi / float(np.mean(np.diff(t[:8]))))
    dt = float(np.median(np.diff(time)))
    grid = np.arange(time[0], time[-1], dt)
    values = np.interp(grid, time, signal)
    n = 16 * max(64, values.size)
    spectrum = np.abs(np.fft.rfft(values - values.mean(), n))
    freqs = np.fft.rfftfreq(n, dt)
    spectrum[freqs < 0.5] = 0.0
    out.append(2.0 * math.pi * float(freqs[int(np.argmax(spectrum))]))
    return out


def _log_decrement(time: np.ndarray, signal: np.ndarray) -> float:
    """Damping ratio from the logarithmic decrement of successive positive peaks (NaN if < 2)."""
    s = signal - np.median(signal[-max(3, signal.size // 5) :])
    peaks = [k for k in range(1, s.size - 1) if s[k] > s[k - 1] and s[k] >= s[k + 1] and s[k] > 0]
    if s[0] > s[1] and s[0] > 0:
        peaks.insert(0, 0)
    if len(peaks) < 2:
        return float("nan")
    amplitudes = s[peaks]
    keep = amplitudes > 0.1 * amplitudes[0]
    amplitudes = amplitudes[keep]
    if amplitudes.size < 2:
        return float("nan")
    delta = math.log(amplitudes[0] / amplitudes[-1]) / (amplitudes.size - 1)
    return delta / math.sqrt(4 * math.pi**2 + delta**2)


def analyse_decay(
    decay: Trajectory | tuple[np.ndarray, np.ndarray],
    equilibrium: Sequence[float] | str = "last",
    axial_direction: Sequence[float] | None = None,
    settle_band: float = 0.05,
    start_s: float = 0.0,
) -> DecayAnalysis:
    """Measure one free decay.

    Parameters
    ----------
    decay : a trajectory with channels ``tip_x, tip_y, tip_z`` (mm), or ``(time, positions)``
        with positions (samples, 3). NaN rows (dropped frames) are ignored.
    equilibrium : ``"last"`` (the last sample, like the real records), ``"tail"`` (median of the
        last 20 %), or a 3-vector (mm).
    axial_direction : the manipulator's long axis at equilibrium (default world x).
    settle_band : settling threshold as a fraction of the initial deflection.
    start_s : analyse from this time after the first sample (skip a release transient).
    """
    if isinstance(decay, Trajectory):
        time, positions = decay.time, decay.channels(TIP_CHANNELS)
    else:
        time, positions = (np.asarray(a, dtype=float) for a in decay)
    if positions.ndim != 2 or positions.shape[1] != 3 or positions.shape[0] != time.shape[0]:
        raise ValueError(
            f"decay positions must be (samples, 3) with one row per time; received {positions.shape}"
        )
    if not 0 < settle_band < 1:
        raise ValueError(f"`settle_band` must be in (0, 1); received {settle_band!r}")
    if not np.isfinite(start_s) or start_s < 0:
        raise ValueError(f"`start_s` must be a non-negative number; received {start_s!r}")
    ok = np.all(np.isfinite(positions), axis=1) & (time >= time[0] + start_s - 1e-9)
    time, positions = time[ok] - time[ok][0], positions[ok]
    if time.size < 12:
        raise ValueError(f"a decay needs at least 12 valid samples; received {time.size}")
    if isinstance(equilibrium, str):
        if equilibrium == "last":
            eq = positions[-1]
        elif equilibrium == "tail":
            eq = np.median(positions[-max(3, time.size // 5) :], axis=0)
        else:
            raise ValueError(f"`equilibrium` must be 'last', 'tail' or a 3-vector; received {equilibrium!r}")
    else:
        eq = np.asarray(equilibrium, dtype=float)
        if eq.shape != (3,):
            raise ValueError(f"`equilibrium` must be a 3-vector; received shape {eq.shape}")
    local = (positions - eq) @ _frame(axial_direction).T
    axial, transverse = local[:, 0], local[:, 1:]
    # Principal bending direction of this decay.
    _, _, vt = np.linalg.svd(transverse - transverse.mean(axis=0), full_matrices=False)
    principal = transverse @ vt[0]
    if abs(principal[0]) > 0 and principal[0] < 0:
        principal = -principal
    direction = math.degrees(math.atan2(vt[0][1], vt[0][0]))

    zeta_ld = _log_decrement(time, principal)
    zeta0 = float(np.clip(zeta_ld, 0.01, 0.5)) if np.isfinite(zeta_ld) else 0.1

    def residual(p: np.ndarray) -> np.ndarray:
        omega_n, zeta = p[0], p[1]
        sigma, omega = zeta * omega_n, omega_n * math.sqrt(max(1.0 - zeta**2, 1e-12))
        env = np.exp(-sigma * time)
        out = []
        for j in range(2):
            a, b, c = p[2 + 3 * j : 5 + 3 * j]
            out.append(env * (a * np.cos(omega * time) + b * np.sin(omega * time)) + c - transverse[:, j])
        return np.concatenate(out)

    best = None
    for omega0 in _initial_frequencies(time, principal):
        for scale in (1.0, 0.85, 1.15):
            start = np.array(
                [max(omega0 * scale, 0.2), zeta0, transverse[0, 0], 0.0, 0.0, transverse[0, 1], 0.0, 0.0]
            )
            fit = least_squares(
                residual, start, bounds=([0.1, 0.0] + [-np.inf] * 6, [np.inf, 0.9] + [np.inf] * 6)
            )
            if best is None or fit.cost < best.cost:
                best = fit
    omega_n, zeta = float(best.x[0]), float(best.x[1])
    sigma = zeta * omega_n
    radius = np.linalg.norm(transverse, axis=1)
    initial = float(radius[0])
    settling = math.log(1.0 / settle_band) / sigma if sigma > 0 else float("inf")
    outside = np.flatnonzero(radius > settle_band * max(initial, 1e-12))
    measured = float(time[outside[-1] + 1]) if outside.size and outside[-1] + 1 < time.size else float("nan")
    rmse = float(np.sqrt(np.mean(best.fun**2)))
    return DecayAnalysis(
        first_mode_hz=omega_n / (2 * math.pi),
        damping_ratio=zeta,
        settling_time_s=settling,
        settling_time_measured_s=measured,
        axial_range_mm=float(np.ptp(axial)),
        initial_deflection_mm=initial,
        direction_deg=direction,
        log_decrement_damping_ratio=zeta_ld,
        fit_rmse_mm=rmse,
        duration_s=float(time[-1]),
    )


def summarize_decays(analyses: Sequence[DecayAnalysis]) -> dict[str, Any]:
    """Median (and range) of each figure over several decays."""
    if not analyses:
        raise ValueError("`analyses` must hold at least one decay analysis; received none")
    out: dict[str, Any] = {"n_decays": len(analyses)}
    for field in dataclasses.fields(DecayAnalysis):
        values = np.array([getattr(a, field.name) for a in analyses], dtype=float)
        finite = values[np.isfinite(values)]
        out[field.name] = float(np.median(finite)) if finite.size else float("nan")
        out[f"{field.name}_range"] = [float(finite.min()), float(finite.max())] if finite.size else None
    return out


def plot_decay(decay: Trajectory, analysis: DecayAnalysis | None = None, ax: Any = None) -> tuple[Any, Any]:
    """Plot the tip channels of a decay (relative to its last sample); returns (fig, ax)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 3))
    else:
        fig = ax.figure
    tip = decay.channels(TIP_CHANNELS)
    finite = tip[np.all(np.isfinite(tip), axis=1)]
    rel = tip - (finite[-1] if finite.size else 0.0)
    for j, name in enumerate(TIP_CHANNELS):
        ax.plot(decay.time - decay.time[0], rel[:, j], label=name, lw=1)
    title = decay.metadata.get("name", "decay")
    if analysis is not None:
        title += f": {analysis.first_mode_hz:.2f} Hz, zeta {analysis.damping_ratio:.3f}"
    ax.set(xlabel="time (s)", ylabel="tip - final (mm)", title=title)
    ax.legend(loc="upper right", fontsize=7)
    return fig, ax
