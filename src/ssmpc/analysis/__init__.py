"""Analysis of measurements shared by simulated and real data (free decays)."""

from ssmpc.analysis.decay import DecayAnalysis, analyse_decay, plot_decay, summarize_decays

__all__ = ["DecayAnalysis", "analyse_decay", "plot_decay", "summarize_decays"]
