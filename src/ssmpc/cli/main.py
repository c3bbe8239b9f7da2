"""The ``ssmpc`` command line. Each sub-command lives in its own module with a ``register``.

Errors a user can cause (bad files, bad options) print one line ``ssmpc: error: ...`` and exit 2;
no traceback. ``SSMPC_DEBUG=1`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from ssmpc import __version__
from ssmpc.cli.common import CommandError, OneLineArgumentParser
from ssmpc.hardware.safety import EmergencyStop

#: Sub-command modules; each defines ``register(subparsers)``.
COMMAND_MODULES = (
    "ssmpc.cli.testbed_commands",
    "ssmpc.cli.model_commands",
    "ssmpc.cli.bench_commands",
    "ssmpc.cli.compare_commands",
    "ssmpc.cli.tune_commands",
    "ssmpc.cli.track_commands",
    "ssmpc.cli.reproduce_commands",
    "ssmpc.cli.sweep_commands",
    "ssmpc.cli.rig_commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(
        prog="ssmpc",
        description="Motion compensation with soft laser manipulators using data-driven surrogate models.",
    )
    parser.add_argument("--version", action="version", version=f"ssmpc {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("ssmpc: interrupted", file=sys.stderr)
        return 130
    except EmergencyStop as error:  # a rig stopped in its safe state: say why, no traceback
        if os.environ.get("SSMPC_DEBUG"):
            raise
        print(f"ssmpc: error: the rig stopped in its safe state ({error})", file=sys.stderr)
        return 2
    except (
        CommandError,
        ValueError,
        TypeError,
        KeyError,
        FileNotFoundError,
        PermissionError,
        OSError,
    ) as error:
        if os.environ.get("SSMPC_DEBUG"):
            raise
        message = str(error) if not isinstance(error, KeyError) else str(error.args[0])
        print(f"ssmpc: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
