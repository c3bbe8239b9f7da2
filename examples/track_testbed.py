"""Collect data on the MuJoCo testbed, fit an SSM and track a circle with its MPC.

    python examples/track_testbed.py [--quick] [--design diamond_70A] [--reference circle_2s]

The paper's protocols (free decays released by hand, forced runs) at CI size with ``--quick``
(and a search-free SSM and a one-period run), else at full size; the closed loop runs at the
tracker rate with the default :class:`ssmpc.TrackingSettings`.
"""

from __future__ import annotations

import argparse

import ssmpc

#: ``--quick``: no hyper-parameter search (the shared input path still chooses its lag)
QUICK_SSM = {"n_state": 4, "order": 2, "alpha": 1e-4}


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CI size: small data, fixed model, short run")
    parser.add_argument("--design", default="diamond_70A")
    parser.add_argument("--reference", default="circle_2s")
    args = parser.parse_args(argv)

    protocol = ssmpc.ProtocolConfig.quick() if args.quick else ssmpc.ProtocolConfig()
    decays = ssmpc.collect_decays(args.design, seed=0, config=protocol, progress=False)
    forced = ssmpc.collect_forced(args.design, seed=0, config=protocol, progress=False)
    config = QUICK_SSM if args.quick else {}
    model, _ = ssmpc.fit_model("ssm", decays, forced, config, input_delay=1 if args.quick else "auto")
    print(f"SSM: {model.n_state_} states, dead time {model.input_delay_} samples")

    reference = ssmpc.generate_reference(args.reference, args.design)
    plant = ssmpc.TestbedPlant(args.design, seed=1)
    period = float(reference.metadata["period_s"])
    result = ssmpc.track(plant, model, reference, duration=period if args.quick else None)
    metrics = result.metrics
    print(f"{args.reference} on {args.design}: mean tip error {metrics['mean_error_mm']:.2f} mm "
          f"(p95 {metrics['p95_error_mm']:.2f} mm)")
    return metrics


if __name__ == "__main__":
    main()
