"""Report sections built from one part of the results: the ablation and the seed intervals.

Each returns report blocks (see :mod:`ssmpc.report.writer`), so the writer only places them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["Block", "ablation_blocks", "fmt", "seed_blocks"]

Block = tuple[Any, ...]


def fmt(value: Any, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; a dash for a missing or non-finite value."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def _interval(v: Mapping[str, Any]) -> str:
    return f"{fmt(v.get('mean'))} [{fmt(v.get('low'))}, {fmt(v.get('high'))}]"


def _lag(row: Mapping[str, Any], controller: str) -> str:
    """The shared path's lag in ms; "—" for no lag (a model on its own input path: the default
    Koopman and CC, the paper-plain SSM)."""
    if row.get("input_path", "own") == "shared" and row.get("input_lag_s") is not None:
        return f"{1e3 * row['input_lag_s']:.0f}"
    return "own" if _former_default_ssm(row, controller) else "—"


def _former_default_ssm(row: Mapping[str, Any], controller: str) -> bool:
    """A results file from before the SSM went through the shared path: its SSM-MPC row (no
    ``input_features`` key at all) had its own lag, creep states and |u| features."""
    return controller == "SSM-MPC" and "input_features" not in row


def _extras(row: Mapping[str, Any], controller: str) -> str:
    """The shared path's |u| features and creep set ("abs(u), creep 0.5/3 s": no pipes in a table
    cell); "—" for none (the lag-only path, a model on its own input path)."""
    if row.get("input_path", "own") != "shared":
        return "own" if _former_default_ssm(row, controller) else "—"
    parts = ["abs(u)"] if row.get("input_features") == "abs" else []
    taus = row.get("creep_time_constants_s") or []
    if taus:
        parts.append("creep " + "/".join(f"{t:g}" for t in taus) + " s")
    if row.get("path_unavailable"):
        parts.append("n/a: " + ", ".join(sorted(row["path_unavailable"])))
    return ", ".join(parts) or "—"


def ablation_blocks(ablation: Mapping[str, Any]) -> list[Block]:
    """The ablation table: the default controllers and the variants, same data and tuning."""
    rows = [
        [
            design,
            controller,
            fmt(v["mean_error_mm"]),
            fmt(v["p95_error_mm"]),
            fmt(v.get("laser_spot_mm")),
            str(v.get("input_delay")),
            fmt(v.get("minus_ssm_mpc_mm")),
            _lag(v, controller),
            _extras(v, controller),
        ]
        for design, controllers in ablation.items()
        for controller, v in controllers.items()
    ]
    header = [
        "design",
        "controller",
        "mean (mm)",
        "p95 (mm)",
        "spot (mm)",
        "dead time",
        "- SSM-MPC (mm)",
        "lag (ms)",
        "abs(u), creep",
    ]
    former = any(
        _former_default_ssm(v, controller)
        for controllers in ablation.values()
        for controller, v in controllers.items()
    )
    note: list[Block] = [
        (
            "p",
            "These results are from an earlier version, whose SSM-MPC had its own input lag, creep "
            "states and |u| features ('own'), not the shared path described below.",
        )
    ]
    return [
        ("h2", "Ablation"),
        ("table", header, rows),
        *(note if former else []),
        (
            "p",
            "SSM-MPC is the SSM (C_r refined on the forced runs' simulation error) behind the full "
            "shared input path: dead time (samples) and a first-order actuator lag (ms) chosen "
            "together by held-out forced-run prediction, abs(u) features when every input swings both "
            "ways about rest, and creep filters (none or 0.5/3 s, chosen by the same held-out "
            "prediction). SSM-MPC-plain is the paper's SSM (C_r by ridge regression on the derivative "
            "residual, its own input path: the dead time only), fitted on the same data with the same "
            "dead-time search and tuned by the same procedure as the other controllers. The +path rows "
            "put the lag-only shared path in front of the paper-plain SSM, the Koopman and the "
            "constant-curvature model, the +path+creep rows the full path; — marks no lag (the default "
            "Koopman and CC, the paper-plain SSM); 'n/a' lists the options a model cannot take (CC: "
            "its input map comes from the cable names, one gain per bending plane).",
        ),
    ]


def seed_blocks(seeds: Mapping[str, Any]) -> list[Block]:
    """The seed section: every controller's mean with its 95 % interval, and the paired differences."""
    blocks: list[Block] = [("h2", f"Over {len(seeds['seeds'])} seeds")]
    rows = [
        [
            design,
            controller,
            _interval(v["mean_error_mm"]),
            _interval(v["laser_spot_mm"]),
            _interval(v.get("laser_spot_predicted_mm", {})),
        ]
        for design, summary in seeds["designs"].items()
        for controller, v in summary["controllers"].items()
    ]
    header = ["design", "controller", "tip error (mm) [95 %]", "spot, known (mm) [95 %]", "spot, predicted"]
    blocks.append(("table", header, rows))
    rows = [
        [design, name, _interval(d["mean_error_mm"]), d["verdict"]]
        for design, summary in seeds["designs"].items()
        for name, d in summary["differences"].items()
    ]
    blocks.append(("table", ["design", "paired difference", "mm [95 %]", "in words"], rows))
    rows = [
        [design, name, ref, _interval(v)]
        for design, summary in seeds["designs"].items()
        for name, d in summary["differences"].items()
        for ref, v in d["references"].items()
    ]
    blocks.append(("table", ["design", "paired difference", "reference", "mm [95 %]"], rows))
    blocks.append(
        (
            "p",
            f"Seeds {seeds['seeds']}: each seed collects its own data and draws its own plant and tracker "
            "noise. Intervals are Student's t over the seeds; a difference is paired by seed (the same "
            "data, plant and references for both controllers). The tables above are the base seed's.",
        )
    )
    return blocks
