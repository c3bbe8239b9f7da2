"""Sweeps over a population of designs: spec, one task per point, local or Dask executors.

``ssmpc sweep --spec SPEC --out DIR`` (:mod:`ssmpc.cli.sweep_commands`) runs
:func:`run_sweep`: the points of a :class:`SweepSpec` (random samples or a grid around a base
design), each one collect-fit-tune-track task of the ``ssmpc reproduce`` pipeline, with results
in one table (CSV + JSON) and plots of error against each varied parameter.
"""

from ssmpc.sweep.plots import plot_error_vs_parameter, write_plots
from ssmpc.sweep.points import execute_point, plan_points, point_design, run_point
from ssmpc.sweep.run import EXECUTORS, population_summary, results_table, run_sweep, table_csv
from ssmpc.sweep.spec import EXTRA_KNOBS, Parameter, PointSettings, SweepSpec, load_spec

__all__ = [
    "EXECUTORS",
    "EXTRA_KNOBS",
    "Parameter",
    "PointSettings",
    "SweepSpec",
    "execute_point",
    "load_spec",
    "plan_points",
    "plot_error_vs_parameter",
    "point_design",
    "population_summary",
    "results_table",
    "run_point",
    "run_sweep",
    "table_csv",
    "write_plots",
]
