"""Sub-commands of the testbed: ``ssmpc designs``, ``ssmpc testbed characterize``, ``ssmpc collect``."""

from __future__ import annotations

import argparse
from typing import Any

from ssmpc.cli.common import print_json

__all__ = ["register"]


def _designs(args: argparse.Namespace) -> int:
    from ssmpc.testbed.design import list_designs, load_design

    rows = []
    for name, path in list_designs().items():
        design = load_design(path)
        rows.append(
            {
                "name": name,
                "path": str(path),
                "description": design.description,
                "notch_shape": design.geometry.notch_shape,
                "shore_a": design.material.shore_a,
                "youngs_modulus_mpa": round(design.material.modulus_mpa, 3),
            }
        )
    if args.json:
        print_json({"designs": rows})
    else:
        for row in rows:
            print(
                f"{row['name']:<18} {row['notch_shape']:<12} {row['shore_a']:g}A "
                f"E={row['youngs_modulus_mpa']:.1f} MPa  {row['description']}"
            )
    return 0


def _print_table(result: dict[str, Any]) -> None:
    for key, value in result.items():
        if isinstance(value, float):
            print(f"{key:<24} {value:.4g}")
        elif isinstance(value, list) and 0 < len(value) <= 6 and all(isinstance(v, float) for v in value):
            print(f"{key:<24} " + " ".join(f"{v:.4g}" for v in value))
        elif not isinstance(value, list | dict):
            print(f"{key:<24} {value}")


def _characterize(args: argparse.Namespace) -> int:
    from ssmpc.testbed.characterize import characterize_design, characterize_real

    if args.design is None and args.real is None:
        raise ValueError("give `--design NAME|PATH` and/or `--real PATH`; received neither")
    if args.n_decays < 2:
        raise ValueError(f"`--n-decays` must be >= 2; received {args.n_decays}")
    simulated = (
        characterize_design(args.design, seed=args.seed, n_decays=args.n_decays) if args.design else None
    )
    real = characterize_real(args.real) if args.real else None
    result = (
        simulated if real is None else real if simulated is None else {"simulated": simulated, "real": real}
    )
    if args.json:
        print_json(result)
    elif simulated is not None and real is not None:
        print("simulated:")
        _print_table(simulated)
        print("real:")
        _print_table(real)
    else:
        _print_table(result)
    return 0


def _collect(args: argparse.Namespace) -> int:
    from ssmpc.testbed.protocols import collect_all

    if args.plant or args.config or args.runtime == "wallclock":
        from ssmpc.cli.rig_commands import run_collect_on_rig

        return run_collect_on_rig(args)  # decays and forced runs through a rig
    if args.design is None:
        raise ValueError("`--design` (a design name or file) is required without `--plant`; received none")

    result = collect_all(
        args.design,
        args.out,
        seed=args.seed,
        quick=args.quick,
        plots=args.plots,
        progress=not args.no_progress,
        decay_release=args.decay_release,
    )
    if args.json:
        print_json(result)
    else:
        for key, path in result["files"].items():
            print(f"{key:<18} {path}")
        print(f"collected {result['counts']} for {result['design']} in {result['wall_time_s']:.1f} s")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``designs``, ``testbed`` and ``collect`` to the ``ssmpc`` command line."""
    designs = subparsers.add_parser("designs", help="list the built-in manipulator designs")
    designs.add_argument("--json", action="store_true", help="print JSON")
    designs.set_defaults(handler=_designs)

    testbed = subparsers.add_parser("testbed", help="the simulated testbed")
    testbed_sub = testbed.add_subparsers(dest="testbed_command", metavar="COMMAND", required=True)
    characterize = testbed_sub.add_parser(
        "characterize", help="first mode, damping, settling, axial range, sag, workspace, real-time factor"
    )
    characterize.add_argument("--design", help="built-in design name or path to a design .toml")
    characterize.add_argument("--real", help="real decays file (sorolaser_real NPZ or ssmpc HDF5)")
    characterize.add_argument("--seed", type=int, default=0)
    characterize.add_argument(
        "--n-decays", type=int, default=6, help="simulated decays to analyse (default 6)"
    )
    characterize.add_argument("--json", action="store_true", help="print JSON")
    characterize.set_defaults(handler=_characterize)

    collect = subparsers.add_parser("collect", help="collect decays, forced runs and references of a design")
    collect.add_argument("--design", default=None, help="built-in design name or path to a design .toml")
    collect.add_argument("--out", required=True, help="output directory")
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument("--quick", action="store_true", help="fewer, shorter runs (CI)")
    collect.add_argument(
        "--decay-release",
        choices=("hand", "cables"),
        default=None,
        help="how decays are released: the tip pushed by hand and let go (default, like the real rig) "
        "or the cables pulled and released to pretension",
    )
    collect.add_argument("--plots", action="store_true", help="also write PNG plots and a rendered image")
    collect.add_argument("--no-progress", action="store_true", help="hide the progress bars (stderr)")
    collect.add_argument("--json", action="store_true", help="print a JSON summary")
    from ssmpc.cli.rig_commands import add_rig_arguments

    add_rig_arguments(collect, runtime_default=None)
    collect.set_defaults(handler=_collect)
