"""Laser-spot benchmark: spot error with ``cost="spot"`` per design, controller and tumour mode.

Loads the fitted models of a ``ssmpc reproduce --out DIR`` run (``DIR/artifacts/<design>/<controller>.npz``),
tunes each controller's spot MPC by the shared procedure (:mod:`ssmpc.spot.tuning`, tuning motion,
known motion) and evaluates it with the tumour motion ``known`` and ``predicted`` (tissue coil ->
periodic predictor), on the reproduce's spot seed. Prints mean / p95 spot error, the uncompensated
figure, and the MPC step time (median, p99 of the controller step: targets, predictor and SQP).

    python benchmarks/bench_spot.py --from DIR [--designs NAME ...] [--controllers SSM-MPC ...]
        [--duration 12] [--tuning-duration 6] [--seed 0] [--seeds N] [--json]

``--seeds N`` (a ``ssmpc reproduce --seeds N`` directory) evaluates every seed's own models
(``DESIGN__seedK`` folders) with that seed's spot seed, as the reproduce does, and adds per design,
controller and mode the mean over seeds with its 95 % t interval (``summary``) and the paired
per-seed differences SSM-MPC minus each other controller with their verdicts (``paired_differences``).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from ssmpc.models.io import load_model
from ssmpc.results.comparison import CONTROLLERS
from ssmpc.results.reproduce import SPOT_SEED_OFFSET, seed_label
from ssmpc.results.seeds import interval, paired_difference, verdict
from ssmpc.results.spot import run_spot_task


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", required=True, help="a `ssmpc reproduce --out` directory")
    parser.add_argument("--designs", nargs="*", default=None)
    parser.add_argument("--controllers", nargs="*", default=list(CONTROLLERS))
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--tuning-duration", type=float, default=6.0)
    parser.add_argument("--seed", type=int, default=0, help="the reproduce's base seed")
    parser.add_argument("--seeds", type=int, default=1, help="seeds from --seed on (default 1)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    artifacts = Path(args.source) / "artifacts"
    # the base seed's designs (a `--seeds` run also has DESIGN__seedN folders, with their own seeds)
    base = [p.name for p in artifacts.iterdir() if p.is_dir() and "__seed" not in p.name]
    designs = args.designs or sorted(base)
    unknown = [c for c in args.controllers if c not in CONTROLLERS]
    if unknown:
        parser.error(f"--controllers must be some of {list(CONTROLLERS)}; received {unknown}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1; received {args.seeds}")
    rows = []
    for seed in range(args.seed, args.seed + args.seeds):
        for design in designs:
            rows.extend(evaluate_design(args, artifacts, design, seed, parser))
    summary = []
    if args.seeds > 1:
        for design in designs:
            for controller in args.controllers:
                picked = [r for r in rows if r["design"] == design and r["controller"] == controller]
                entry: dict = {"design": design, "controller": controller, "seeds": len(picked)}
                for mode in ("known", "predicted"):
                    entry[mode] = interval([r[mode]["mean_error_mm"] for r in picked])
                entry["uncompensated"] = interval([r["uncompensated_mean_error_mm"] for r in picked])
                summary.append(entry)
                if not args.json:
                    k, p, u = entry["known"], entry["predicted"], entry["uncompensated"]
                    print(
                        f"{design:16s} {controller:8s} over {len(picked)} seeds: known {k['mean']:.3f} "
                        f"[{k['low']:.3f}, {k['high']:.3f}] mm, predicted {p['mean']:.3f} "
                        f"[{p['low']:.3f}, {p['high']:.3f}] mm, uncompensated {u['mean']:.3f} mm",
                        flush=True,
                    )
    differences = []
    if args.seeds > 1 and "SSM-MPC" in args.controllers:
        for design in designs:
            by = {
                c: sorted(
                    (r for r in rows if r["design"] == design and r["controller"] == c),
                    key=lambda r: r["seed"],
                )
                for c in args.controllers
            }
            for other in (c for c in args.controllers if c != "SSM-MPC"):
                for mode in ("known", "predicted"):
                    diff = paired_difference(
                        [r[mode]["mean_error_mm"] for r in by["SSM-MPC"]],
                        [r[mode]["mean_error_mm"] for r in by[other]],
                    )
                    words = verdict(diff, "SSM-MPC", other)
                    differences.append({"design": design, "mode": mode, "pair": f"SSM-MPC - {other}", **diff})
                    differences[-1]["verdict"] = words
                    if not args.json:
                        print(
                            f"{design:16s} {mode:9s} SSM-MPC - {other}: {diff['mean']:+.3f} "
                            f"[{diff['low']:+.3f}, {diff['high']:+.3f}] mm, {words}"
                        )
    result = {"machine": platform.machine(), "python": platform.python_version(), "results": rows}
    if summary:
        result["summary"] = summary
        result["paired_differences"] = differences
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


def evaluate_design(
    args: argparse.Namespace, artifacts: Path, design: str, seed: int, parser: argparse.ArgumentParser
) -> list[dict]:
    """Every controller of ``design`` at ``seed`` (that seed's models): tuned, then both modes."""
    label = seed_label(design, seed, args.seed)
    design_file = Path(args.source) / "data" / label / "design.toml"
    design_ref = str(design_file) if design_file.exists() else design
    rows = []
    for controller in args.controllers:
        model_file = artifacts / label / f"{controller}.npz"
        if not model_file.exists():
            parser.error(f"no fitted model {model_file}; run `ssmpc reproduce --out {args.source}` first")
        started = time.perf_counter()
        out = run_spot_task(
            design_ref,
            load_model(model_file),
            args.duration,
            seed=seed + SPOT_SEED_OFFSET,
            tuning_duration=args.tuning_duration,
        )
        row = {"design": design, "seed": seed, "controller": controller, "settings": out["settings"]}
        for mode in ("known", "predicted"):
            figures = out[mode]
            row[mode] = {
                "mean_error_mm": figures["mean_error_mm"],
                "p95_error_mm": figures["p95_error_mm"],
                "hit_fraction": figures["hit_fraction"],
                "solve_ms_median": figures["tip"]["solve_ms_median"],
                "solve_ms_p99": figures["tip"]["solve_ms_p99"],
                "deadline_misses": figures["tip"]["deadline_misses"],
                "bound_violations": figures["tip"]["bound_violations"],
            }
            row["uncompensated_mean_error_mm"] = figures["uncompensated"]["mean_error_mm"]
            row["uncompensated_p95_error_mm"] = figures["uncompensated"]["p95_error_mm"]
        row["wall_s"] = time.perf_counter() - started
        rows.append(row)
        k, p = row["known"], row["predicted"]
        print(
            f"{design:16s} seed {seed} {controller:8s} r_weight {out['settings']['r_weight']:.3g} "
            f"known {k['mean_error_mm']:.3f}/{k['p95_error_mm']:.3f} mm  "
            f"predicted {p['mean_error_mm']:.3f}/{p['p95_error_mm']:.3f} mm  "
            f"uncompensated {row['uncompensated_mean_error_mm']:.3f} mm  "
            f"step known {k['solve_ms_median']:.2f}/{k['solve_ms_p99']:.2f}, "
            f"predicted {p['solve_ms_median']:.2f}/{p['solve_ms_p99']:.2f} ms (median/p99)",
            file=sys.stderr if args.json else sys.stdout,
            flush=True,
        )
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
