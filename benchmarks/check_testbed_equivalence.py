"""Check that a change to the testbed plant keeps its behaviour: record, then compare, tip trajectories.

    python benchmarks/check_testbed_equivalence.py --save REF.npz      # with the old code
    python benchmarks/check_testbed_equivalence.py --compare REF.npz   # with the new code [--json]

Scenarios (noise-free tracker, no dropped frames, true tip points at every 40 Hz sample):
four free decays of the collect protocol (hold with a steadying hand, release, 2.5 s), two
forced runs (periodic and smooth random tensions, 6 s), the decays and one forced run without
gravity, and one decay of ``diamond_90A`` (different tension range). ``--compare`` reports, per
scenario, the largest distance (mm) between the old and the new tip points (both feature
points) and passes if every one is well within the sensor noise (``--tolerance``, 0.02 mm).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ssmpc.cli.common import print_json
from ssmpc.testbed import TestbedPlant
from ssmpc.testbed.protocols import ProtocolConfig, decay_tensions, forced_tensions


def _decay(plant: TestbedPlant, hold: np.ndarray, config: ProtocolConfig) -> np.ndarray:
    plant.reset()
    plant.settle(hold, 0.6 * config.hold_s, damping_scale=8.0)
    plant.settle(hold, 0.4 * config.hold_s)
    rows = [plant.true_measurement()]
    for _ in range(int(round(config.decay_duration_s / plant.sample_period))):
        plant.step(plant.input_lower)
        rows.append(plant.true_measurement())
    return np.array(rows)


def _forced(plant: TestbedPlant, index: int, duration: float) -> np.ndarray:
    count = int(round(duration / plant.sample_period))
    tensions, _ = forced_tensions(plant, index, np.arange(count) * plant.sample_period, 1.0, 0, 2.0)
    plant.reset()
    rows = [plant.true_measurement()]
    for u in tensions:
        plant.step(u)
        rows.append(plant.true_measurement())
    return np.array(rows)


def scenarios() -> dict[str, np.ndarray]:
    """Tip trajectories (samples, 6) mm of every scenario."""
    config = ProtocolConfig()
    out: dict[str, np.ndarray] = {}
    for label, gravity in (("", None), ("nogravity_", (0.0, 0.0, 0.0))):
        plant = TestbedPlant("diamond_70A", sensor_noise_mm=0.0, dropout_probability=0.0, gravity=gravity)
        holds = decay_tensions(plant.design, 18, 0, config.decay_fraction)
        for k in (0, 5, 9, 13):
            out[f"{label}decay{k:02d}"] = _decay(plant, holds[k], config)
        for k in (0, 1) if not label else (1,):
            out[f"{label}forced{k:02d}"] = _forced(plant, k, 6.0)
    stiff = TestbedPlant("diamond_90A", sensor_noise_mm=0.0, dropout_probability=0.0)
    out["diamond_90A_decay03"] = _decay(stiff, decay_tensions(stiff.design, 18, 0, config.decay_fraction)[3], config)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="PATH", help="record the scenarios into an NPZ file")
    group.add_argument("--compare", metavar="PATH", help="compare with a recorded NPZ file")
    parser.add_argument("--tolerance", type=float, default=0.02, help="mm; the sensor noise is 0.1 mm")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    start = time.process_time()
    runs = scenarios()
    cpu = time.process_time() - start
    if args.save:
        np.savez(args.save, **runs)
        print(f"saved {len(runs)} scenarios to {args.save} ({cpu:.1f} s CPU)")
        return
    with np.load(args.compare) as reference:
        missing = sorted(set(reference.files) ^ set(runs))
        if missing:
            raise SystemExit(f"scenarios differ between the reference and this run: {missing}")
        result: dict = {"tolerance_mm": args.tolerance, "cpu_s": cpu, "max_difference_mm": {}}
        for name in reference.files:
            old, new = reference[name], runs[name]
            diff = np.maximum(
                np.linalg.norm(old[:, :3] - new[:, :3], axis=1), np.linalg.norm(old[:, 3:] - new[:, 3:], axis=1)
            )
            result["max_difference_mm"][name] = float(diff.max())
            result.setdefault("motion_range_mm", {})[name] = float(np.ptp(old[:, :3], axis=0).max())
    worst = max(result["max_difference_mm"].values())
    result["worst_mm"] = worst
    result["passed"] = bool(worst <= args.tolerance)
    if args.json:
        print_json(result)
    else:
        for name, value in result["max_difference_mm"].items():
            print(f"{name:<22} max |old - new| {value:.5f} mm   (motion {result['motion_range_mm'][name]:.1f} mm)")
        print(f"worst {worst:.5f} mm, tolerance {args.tolerance} mm: {'PASS' if result['passed'] else 'FAIL'}")
    sys.exit(0 if result["passed"] else 1)


if __name__ == "__main__":
    main()
