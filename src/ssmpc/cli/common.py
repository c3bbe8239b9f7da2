"""Helpers shared by the sub-commands: JSON output and progress bars."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

__all__ = ["print_json", "to_jsonable"]


def to_jsonable(value: Any) -> Any:
    """Convert NumPy scalars/arrays and tuples to plain JSON types, recursively."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def print_json(value: Any) -> None:
    """Print ``value`` as indented JSON on stdout (the only thing ``--json`` prints there)."""
    json.dump(to_jsonable(value), sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")
