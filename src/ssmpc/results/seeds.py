"""Figures over several seeds: means with 95 % intervals and paired controller differences.

``ssmpc reproduce --seeds N`` runs the whole pipeline for seeds ``seed .. seed + N - 1``: the data
collection, the plant's noise and the tracker's noise all change with the seed. The seeds are the
independent units: a figure's interval is Student's t interval of its per-seed values, and a
comparison between two controllers is *paired* (the same seed means the same data, plant and
references for both), its interval that of the per-seed differences.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["interval", "paired_difference", "seed_summary", "verdict"]

#: The comparisons the report makes (first minus second).
PAIRS = (("SSM-MPC", "LK-MPC"), ("SSM-MPC", "CC-MPC"))


def interval(values: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """Mean and Student's t interval of ``values`` (non-finite values dropped; NaN bounds below two)."""
    array = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    out: dict[str, Any] = {"n": int(array.size), "values": array.tolist()}
    if array.size == 0:
        return out | {"mean": float("nan"), "low": float("nan"), "high": float("nan")}
    mean = float(np.mean(array))
    if array.size < 2:
        return out | {"mean": mean, "low": float("nan"), "high": float("nan")}
    half = float(stats.t.ppf(0.5 + level / 2, array.size - 1) * np.std(array, ddof=1) / math.sqrt(array.size))
    return out | {"mean": mean, "low": mean - half, "high": mean + half}


def verdict(difference: Mapping[str, Any], first: str, second: str) -> str:
    """Plain words for a paired difference ``first - second`` of errors (lower is better)."""
    low, high = difference.get("low"), difference.get("high")
    if low is None or high is None or not (math.isfinite(low) and math.isfinite(high)):
        return f"{first} vs {second}: too few seeds for an interval"
    if high < 0:
        return f"{first} better than {second} at 95 %"
    if low > 0:
        return f"{first} worse than {second} at 95 %"
    return f"{first} and {second} not distinguishable at 95 %"


def paired_difference(first: Sequence[float], second: Sequence[float]) -> dict[str, Any]:
    """Interval of the per-seed differences ``first - second`` (pairs with a missing side dropped)."""
    pairs = [
        a - b
        for a, b in zip(first, second, strict=True)
        if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
    ]
    return interval(pairs)


def _mean_over_references(tracking: Mapping[str, Mapping[str, Any]]) -> float:
    values = [v.get("mean_error_mm") for v in tracking.values()]
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if len(finite) == len(values) and finite else float("nan")


def _series(
    records: Mapping[int, Mapping[str, Any]], controller: str, reference: str | None = None
) -> list[float]:
    """Per seed: the controller's mean error over the references (or on one reference); NaN if absent."""
    values = []
    for entries in records.values():
        entry = entries.get(controller)
        if entry is None:
            values.append(float("nan"))
        elif reference is None:
            values.append(_mean_over_references(entry["tracking"]))
        else:
            value = entry["tracking"].get(reference, {}).get("mean_error_mm")
            values.append(float("nan") if value is None else float(value))
    return values


def _spot_series(
    records: Mapping[int, Mapping[str, Any]], controller: str, mode: str = "known"
) -> list[float]:
    """Per seed: the mean spot error with the tumour motion known (the record's top level) or
    predicted (its ``predicted`` entry); NaN where absent."""
    values = []
    for entries in records.values():
        spot = entries.get(controller, {}).get("laser_spot", {})
        value = (spot if mode == "known" else spot.get("predicted", {})).get("mean_error_mm")
        values.append(float("nan") if value is None else float(value))
    return values


def seed_summary(per_seed: Mapping[int, Mapping[str, Mapping[str, Mapping[str, Any]]]]) -> dict[str, Any]:
    """Summarise ``{seed: {design: {controller: control record}}}`` (a record has ``tracking`` and
    ``laser_spot``).

    Returns per design: ``controllers[c]`` with ``mean_error_mm`` (the mean over the references, as
    an interval over seeds), ``references[ref]``, ``laser_spot_mm`` (tumour motion known) and
    ``laser_spot_predicted_mm`` (predicted) intervals; ``differences``
    with the paired SSM - LK and SSM - CC intervals (overall and per reference) and their verdicts.
    """
    seeds = sorted(per_seed)
    designs = list(dict.fromkeys(d for s in seeds for d in per_seed[s]))
    out: dict[str, Any] = {"seeds": seeds, "level": 0.95, "designs": {}}
    for design in designs:
        records = {s: per_seed[s].get(design, {}) for s in seeds}
        controllers = list(dict.fromkeys(c for r in records.values() for c in r))
        references = list(
            dict.fromkeys(ref for r in records.values() for e in r.values() for ref in e["tracking"])
        )
        summary: dict[str, Any] = {"controllers": {}, "differences": {}}
        for controller in controllers:
            summary["controllers"][controller] = {
                "mean_error_mm": interval(_series(records, controller)),
                "references": {ref: interval(_series(records, controller, ref)) for ref in references},
                "laser_spot_mm": interval(_spot_series(records, controller)),
                "laser_spot_predicted_mm": interval(_spot_series(records, controller, "predicted")),
            }
        for first, second in PAIRS:
            if first not in controllers or second not in controllers:
                continue
            overall = paired_difference(_series(records, first), _series(records, second))
            summary["differences"][f"{first} - {second}"] = {
                "mean_error_mm": overall,
                "verdict": verdict(overall, first, second),
                "references": {
                    ref: paired_difference(_series(records, first, ref), _series(records, second, ref))
                    for ref in references
                },
            }
        out["designs"][design] = summary
    return out
