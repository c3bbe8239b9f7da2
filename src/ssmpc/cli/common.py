"""Helpers shared by the sub-commands: JSON output and progress bars."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from ssmpc.io import atomic_path, to_jsonable

__all__ = ["CommandError", "OneLineArgumentParser", "model_label", "print_json", "save_figure", "to_jsonable"]


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Write a matplotlib figure atomically; the format follows the suffix (PNG without one)."""
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=dpi, format=target.suffix.lstrip(".").lower() or "png")
    return target


def print_json(value: Any) -> None:
    """Print ``value`` as indented JSON on stdout (the only thing ``--json`` prints there)."""
    json.dump(to_jsonable(value), sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")


class CommandError(Exception):
    """A command failed for a reason the user can fix; the message is shown as is."""


class OneLineArgumentParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line ``ssmpc: error: ...`` (exit status 2).

    argparse prints the whole usage text before the error; a bad option then reads like a crash.
    Sub-parsers inherit the class, so using it for the top-level parser covers every command.
    """

    def error(self, message: str) -> NoReturn:
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{command}: " if command else ""
        hint = f" (see `{self.prog} --help`)"
        self.exit(2, f"ssmpc: error: {where}{message}{hint}\n")


def model_label(model: Any) -> str:
    """A model's name for printouts: its ``label`` (``ssm+path`` behind the shared input path), or
    its kind for a model object without one."""
    return str(getattr(model, "label", model.kind))
