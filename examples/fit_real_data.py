"""Fit the three surrogates on the bundled real measurements and score them on held-out decays.

    python examples/fit_real_data.py [--quick] [--out DIR]

The SSM, linear Koopman and constant-curvature models are fitted by the same procedure
(:func:`ssmpc.fit_model`: the input dead time is chosen by held-out prediction, the SSM's input
path with it) on decays 0-7 and both forced runs; decays 8-9 are held out. ``--quick`` fixes the
SSM's searched hyper-parameters and the dead time (seconds instead of a minute). With ``--out`` the
models are written as ``DIR/KIND.npz``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import ssmpc

#: ``--quick``: no hyper-parameter search, the faster control-matrix fit, no CC refinement
QUICK_CONFIGS = {
    "ssm": {
        "n_state": 4,
        "order": 2,
        "alpha": 1e-4,
        "control_fit": "derivative",
    },
    "koopman": {},
    "cc": {"refine": False},
}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fixed hyper-parameters, fixed dead time")
    parser.add_argument("--out", type=Path, help="folder for the fitted model files")
    args = parser.parse_args(argv)

    decays, forced = ssmpc.load_real_data()
    train, held_out = decays[:8], decays[8:]
    scores: dict[str, dict[str, float]] = {}
    for kind in ("ssm", "koopman", "cc"):
        config = QUICK_CONFIGS[kind] if args.quick else {}
        model, delay = ssmpc.fit_model(kind, train, forced, config, input_delay=1 if args.quick else "auto")
        predicted = [model.predict(t) for t in held_out]
        errors = ssmpc.prediction_errors(held_out, predicted)
        scores[kind] = {"mean_error_mm": errors["mean_error_mm"], "input_delay": delay["input_delay"]}
        print(f"{kind:8s} n_state={model.n_state_:2d} delay={model.input_delay_} "
              f"held-out decays: {errors['mean_error_mm']:.3f} mm")
        if args.out:
            print("  wrote", ssmpc.save_model(args.out / f"{kind}.npz", model))
    return scores


if __name__ == "__main__":
    main()
