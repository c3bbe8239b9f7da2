"""The schema of ``DIR/results.json`` written by ``ssmpc reproduce`` (schema_version 1).

All lengths are mm, times s unless the key says ms; NaN is written as null. The report reads it as
the frozen records of :mod:`ssmpc.report.records`.

``schema_version`` : int, this schema (1).
``config`` : the resolved :class:`~ssmpc.results.reproduce.ReproduceConfig` (``to_dict``), plus
    ``model_configs`` (hyper-parameters per model kind) and ``paper`` (the paper's figures).
``software`` : versions of python, numpy, scipy, mujoco, ssmpc and the platform string.
``tracking[design][controller][reference]`` : closed-loop figures of one reference, true tip vs
    reference after the first period: ``mean_error_mm``, ``p95_error_mm``, ``measured_mean_error_mm``
    (what the tracker sees), ``solve_ms_median``, ``solve_ms_p99``, ``deadline_misses``,
    ``bound_violations``.
``overall[design][controller]`` : ``mean_error_mm`` / ``p95_error_mm`` averaged over the references
    (the paper's "overall average"), ``paper_mean_error_mm`` (null where the paper gives none),
    ``median_error_mm`` (median over the references), ``worst_reference`` / ``worst_error_mm``.
``prediction[design][model]`` : open-loop prediction of held-out forced runs (another seed) from
    identical initial samples and inputs: ``mean_error_mm``, ``rmse_mm``, ``nmte_percent``,
    ``n_samples``, ``n_trajectories``.
``timing[controller]`` : MPC step time pooled over every closed-loop step of every design and
    reference: ``solve_ms_median``, ``solve_ms_p99``, ``deadline_misses``, ``steps``, ``deadline_ms``.
``laser_spot[design][controller]`` : spot-to-tumour distance on the tissue moved by the Stewart
    platform: ``mean_error_mm``, ``p95_error_mm``, ``max_error_mm``, ``hit_fraction``,
    ``uncompensated_mean_error_mm`` / ``uncompensated_p95_error_mm`` (tip held at rest),
    ``tip_mean_error_mm`` (tip vs its reference), with ``cost="spot"`` and the tumour motion known
    (``mode``); ``predicted`` holds the same figures with the tumour predicted from a tissue coil;
    ``settings`` the spot tuning's choice, ``solve_ms_median`` / ``solve_ms_p99`` the MPC step.
``models[design][controller]`` : model summary, chosen input delay, tuned settings, tuning table,
    fit / tune seconds.
``ablation[design][controller]`` (only with ``ablation``) : the default controllers and the
    ablation variants (:data:`ssmpc.results.comparison.ABLATION_VARIANTS`): ``mean_error_mm``,
    ``p95_error_mm`` (over the references), ``laser_spot_mm``, ``model_config``, ``input_delay``,
    ``input_path`` (``own`` or ``shared``), ``input_lag_s`` (the shared path's lag, else None),
    ``input_features`` and ``creep_time_constants_s`` (the shared path's features, ``linear`` or
    ``abs``, and creep set; else None), ``path_unavailable`` (path options the model kind cannot
    take -> why, else None), ``settings``, ``minus_ssm_mpc_mm``.
``seeds`` (only with ``seeds`` > 1, :mod:`ssmpc.results.seeds`) : ``seeds`` (the list), ``level``
    (0.95) and ``designs[design]`` with ``controllers[c]`` (``mean_error_mm``, ``references[ref]``,
    ``laser_spot_mm``, ``laser_spot_predicted_mm``: each ``{"mean", "low", "high", "n", "values"}``
    over the seeds) and
    ``differences["SSM-MPC - LK-MPC" | "SSM-MPC - CC-MPC"]`` (paired by seed: ``mean_error_mm``,
    ``references[ref]``, ``verdict`` in words).
``goals`` : list of ``{"goal", "target_mm", "measured_mm", "met"}`` (the issue's goals).
``run`` : ``jobs``, the tasks run and skipped (cache), seconds per task.
``report`` : paths of report.md, report.html and the figures.
``wall_time_s`` : seconds this invocation took (cached tasks cost nothing).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["PAPER", "REQUIRED_KEYS", "SCHEMA_VERSION", "check_results"]

SCHEMA_VERSION = 1

#: The paper's figures (mean tracking error, mm): default design per controller, other designs SSM-MPC.
PAPER: dict[str, Any] = {
    "default_design": "diamond_70A",
    "mean_error_mm": {"SSM-MPC": 0.27, "LK-MPC": 0.36, "CC-MPC": 0.58},
    "other_designs_ssm_mean_error_mm": 0.40,
}

#: Top-level keys every results.json has.
REQUIRED_KEYS = (
    "schema_version",
    "config",
    "software",
    "tracking",
    "overall",
    "prediction",
    "timing",
    "laser_spot",
    "models",
    "goals",
    "wall_time_s",
)


def check_results(results: Mapping[str, Any]) -> None:
    """ValueError naming the first missing key of the schema (nested figures included)."""
    missing = [k for k in REQUIRED_KEYS if k not in results]
    if missing:
        raise ValueError(
            f"results lack the key(s) {missing}; schema_version {SCHEMA_VERSION} needs {list(REQUIRED_KEYS)}"
        )
    if results["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"`schema_version` must be {SCHEMA_VERSION}; received {results['schema_version']!r}")
    for name in ("python", "numpy", "scipy", "mujoco", "ssmpc"):
        if name not in results["software"]:
            raise ValueError(f"`software` lacks `{name}`")
    for design, controllers in results["tracking"].items():
        for controller, references in controllers.items():
            for reference, figures in references.items():
                for key in ("mean_error_mm", "p95_error_mm"):
                    if key not in figures:
                        raise ValueError(f"`tracking[{design}][{controller}][{reference}]` lacks `{key}`")
    for section, key in (("prediction", "mean_error_mm"), ("laser_spot", "mean_error_mm")):
        for design, entries in results[section].items():
            for name, figures in entries.items():
                if key not in figures:
                    raise ValueError(f"`{section}[{design}][{name}]` lacks `{key}`")
    for controller, figures in results["timing"].items():
        if "solve_ms_median" not in figures:
            raise ValueError(f"`timing[{controller}]` lacks `solve_ms_median`")
