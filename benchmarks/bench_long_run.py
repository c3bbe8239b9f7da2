"""Benchmark: a long closed-loop run on the testbed -- memory growth and solve-time drift (issue 7).

Fits a model on a quick collect of the default design (or reuses ``--data DIR``), then tracks a
periodic reference for ``--minutes`` of simulated time, streaming the log through
:class:`~ssmpc.datasets.IncrementalTrajectoryWriter` to a temporary file. Reports the memory growth
after a warm-up (``tracemalloc``'s traced Python memory and the RSS from ``/proc/self/statm``;
goal < 10 MB), the solve time p50/p99 and the mean true tip error per ``--window-minutes``
window (goal: no drift), the fault counters and the log file's size.

    python benchmarks/bench_long_run.py [--minutes 60] [--model ssm|koopman] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.closed_loop import TrackingSettings, track
from ssmpc.datasets import IncrementalTrajectoryWriter, read_trajectories
from ssmpc.models.delay import fit_model
from ssmpc.testbed import TestbedPlant, load_reference

MODELS = {
    "ssm": ({"reference_encoder": "embedding"}, TrackingSettings(horizon=10, r_weight=1.0)),
    "koopman": (
        {"delays": 1, "dimension": 16},
        TrackingSettings(estimator="ekf", disturbance=True, horizon=20, r_weight=0.1),
    ),
}


def rss_mb() -> float:
    """Resident set size of this process (MB) from ``/proc/self/statm`` (nan elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return float("nan")
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class MonitoredWriter:
    """Streams rows to the log file and samples solve times, errors and memory per window."""

    def __init__(self, writer: IncrementalTrajectoryWriter, names: tuple[str, ...], window_s: float) -> None:
        self.writer = writer
        self.solve = names.index("solve_ms")
        self.meas = [names.index(f"true:{c}") for c in ("tip_x", "tip_y", "tip_z")]
        self.ref = [names.index(f"ref:{c}") for c in ("tip_x", "tip_y", "tip_z")]
        self.window_s = window_s
        self.windows: list[dict[str, float]] = []
        self.memory: list[dict[str, float]] = []
        self._solve: list[float] = []
        self._error: list[float] = []
        self._next_memory = 0.0
        self._started = time.perf_counter()

    def append(self, t: float, row: np.ndarray, command: np.ndarray) -> None:
        self.writer.append(t, row, command)
        self._solve.append(float(row[self.solve]))
        self._error.append(float(np.linalg.norm(row[self.meas] - row[self.ref])))
        if t + 1e-9 >= self._next_memory:  # every simulated 30 s
            self._sample_memory(t)
            self._next_memory += 30.0
        if len(self._solve) * self.writer_dt >= self.window_s - 1e-9:
            self._sample_memory(t)
            self._close_window(t)

    def _sample_memory(self, t: float) -> None:
        current, _ = tracemalloc.get_traced_memory() if tracemalloc.is_tracing() else (float("nan"), 0)
        wall = time.perf_counter() - self._started
        self.memory.append({"sim_s": t, "wall_s": wall, "traced_mb": current / 2**20, "rss_mb": rss_mb()})

    writer_dt = 0.025

    def _close_window(self, t: float) -> None:
        solve = np.asarray(self._solve)
        error = np.asarray(self._error)
        error = error[np.isfinite(error)]
        self.windows.append(
            {
                "end_min": round((t + self.writer_dt) / 60.0, 3),
                "solve_ms_p50": float(np.percentile(solve, 50)),
                "solve_ms_p99": float(np.percentile(solve, 99)),
                "solve_ms_max": float(np.max(solve)),
                "mean_error_mm": float(np.mean(error)) if error.size else float("nan"),
            }
        )
        self._solve, self._error = [], []
        # progress on stderr, so that an interrupted run still shows its figures
        print(
            json.dumps({"window": self.windows[-1], "memory": self.memory[-1]}), file=sys.stderr, flush=True
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (default 60)")
    parser.add_argument("--window-minutes", type=float, default=5.0, help="statistics window (default 5)")
    parser.add_argument("--warmup-minutes", type=float, default=1.0, help="memory baseline after (default 1)")
    parser.add_argument("--model", choices=sorted(MODELS), default="ssm")
    parser.add_argument("--reference", default="circle_4s")
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument("--data", default=None, help="a collect folder to reuse (else a quick collect now)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-tracemalloc", action="store_true", help="RSS only (tracemalloc slows the run)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not args.minutes > 0 or not args.window_minutes > 0 or args.warmup_minutes < 0:
        raise SystemExit("--minutes and --window-minutes must be > 0 and --warmup-minutes >= 0")

    workdir = Path(tempfile.mkdtemp(prefix="ssmpc_long_run_"))
    data = Path(args.data) if args.data else workdir / "data"
    if args.data is None:
        from ssmpc.testbed.protocols import collect_all

        collect_all(args.design, data, seed=args.seed, quick=True, plots=False, progress=False)
    config, settings = MODELS[args.model]
    decays, forced = read_trajectories(data / "decays.h5"), read_trajectories(data / "forced.h5")
    model, _ = fit_model(args.model, decays, forced, config, input_delay=1)
    plant = TestbedPlant(args.design)
    reference = load_reference(args.reference, plant.design, seed=args.seed)
    log_path = workdir / "long_run.h5"
    monitor: dict[str, Any] = {}

    def log_to(names: tuple[str, ...], inputs: tuple[str, ...]) -> MonitoredWriter:
        writer = IncrementalTrajectoryWriter(log_path, names, inputs, metadata={"kind": "closed_loop"})
        monitor["writer"] = MonitoredWriter(writer, names, 60.0 * args.window_minutes)
        monitor["writer"].writer_dt = plant.sample_period
        return monitor["writer"]

    if not args.no_tracemalloc:
        tracemalloc.start()
    started = time.perf_counter()
    result = track(
        plant, model, reference, settings, duration=60.0 * args.minutes, seed=args.seed, log_to=log_to
    )
    wall = time.perf_counter() - started
    if tracemalloc.is_tracing():
        tracemalloc.stop()
    mon: MonitoredWriter = monitor["writer"]
    mon.writer.close()
    if mon._solve:
        mon._close_window(60.0 * args.minutes - plant.sample_period)
    memory = mon.memory
    base = next((m for m in memory if m["sim_s"] >= 60.0 * args.warmup_minutes - 1e-9), memory[0])
    last = memory[-1]
    p99 = [w["solve_ms_p99"] for w in mon.windows]
    figures = {
        "model": args.model,
        "reference": args.reference,
        "simulated_minutes": args.minutes,
        "wall_s": wall,
        "wall_s_per_simulated_minute": wall / args.minutes,
        "tracemalloc": not args.no_tracemalloc,
        "traced_growth_mb": last["traced_mb"] - base["traced_mb"],
        "rss_growth_mb": last["rss_mb"] - base["rss_mb"],
        "rss_mb_after_warmup": base["rss_mb"],
        "rss_mb_end": last["rss_mb"],
        "log_file_mb": log_path.stat().st_size / 2**20,
        "log_rows": len(read_trajectories(log_path)[0].time),
        "solve_ms_p99_first_window": p99[0],
        "solve_ms_p99_last_window": p99[-1],
        "solve_ms_p99_drift": p99[-1] - p99[0],
        "windows": mon.windows,
        "memory": memory,
        "metrics": result.metrics,
    }
    log_path.unlink()
    if args.json:
        json.dump(figures, sys.stdout, indent=2)
        print()
    else:
        print(
            f"{args.model}-MPC, {args.minutes:g} simulated min in {wall:.0f} s; memory growth after "
            f"{args.warmup_minutes:g} min: traced {figures['traced_growth_mb']:+.2f} MB, RSS "
            f"{figures['rss_growth_mb']:+.2f} MB; log {figures['log_file_mb']:.1f} MB"
        )
        for w in mon.windows:
            print(
                f"  to {w['end_min']:6.2f} min: solve p50 {w['solve_ms_p50']:6.2f} ms  p99 "
                f"{w['solve_ms_p99']:6.2f} ms  max {w['solve_ms_max']:7.2f} ms  "
                f"error {w['mean_error_mm']:.3f} mm"
            )
        m = result.metrics
        print(
            f"  mean error {m['mean_error_mm']:.3f} mm, deadline misses {m['deadline_misses']}, dropped "
            f"{m['dropped_frames']}, predicted {m['predicted_frames']}, fallbacks {m['fallbacks']}, "
            f"bound violations {m['bound_violations']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
