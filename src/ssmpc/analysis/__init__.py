"""Analysis of measurements shared by simulated and real data (free decays, tracker noise)."""

from ssmpc.analysis.decay import DecayAnalysis, analyse_decay, plot_decay, summarize_decays
from ssmpc.analysis.noise import (
    frame_noise_estimate_mm,
    frame_noise_mm,
    orientation_noise_estimate_rad,
    orientation_noise_rad,
)

__all__ = [
    "DecayAnalysis",
    "analyse_decay",
    "frame_noise_estimate_mm",
    "frame_noise_mm",
    "orientation_noise_estimate_rad",
    "orientation_noise_rad",
    "plot_decay",
    "summarize_decays",
]
