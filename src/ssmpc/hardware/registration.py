"""Tracker-to-robot registration: put the tracker anywhere, measure in the robot's base frame.

A lab records a few points in both frames, e.g. a probe coil touched to fiducials whose positions
on the robot's base are known (at least 3, not on one line; 6 or more spread over the workspace is
better), as a CSV file with the columns ``tracker_x, tracker_y, tracker_z, robot_x, robot_y,
robot_z`` (mm). ``ssmpc rig register --points FILE.csv --out registration.json`` fits the rigid
transform ``robot = R @ tracker + t`` (least squares, Kabsch / Umeyama without scale) and reports
the fiducial registration error (RMS of the residuals, mm) and the largest residual. The rig's
configuration then names the file (``tracker.registration``, relative to the configuration file):
every tool pose the NDI adapter reads, the tip coil's and the tissue coil's
(``tracker.tissue_tool``), is mapped into the robot's frame before anything else (the rest pose,
the channels). The file is plain JSON.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Registration", "fit_registration", "read_registration_points", "load_registration"]

COLUMNS = ("tracker_x", "tracker_y", "tracker_z", "robot_x", "robot_y", "robot_z")
#: The points' second principal extent must be at least this fraction of the first.
MIN_SPREAD_RATIO = 0.05


@dataclasses.dataclass(frozen=True)
class Registration:
    """``robot = rotation @ tracker + translation`` (mm), with the fit's residuals."""

    rotation: np.ndarray
    translation: np.ndarray
    fre_mm: float = float("nan")
    max_residual_mm: float = float("nan")
    n_points: int = 0

    def apply(self, pose: np.ndarray) -> np.ndarray:
        """A 4x4 tool pose in the tracker's frame -> the same pose in the robot's frame."""
        out = np.array(pose, float)
        out[:3, :3] = self.rotation @ out[:3, :3]
        out[:3, 3] = self.rotation @ out[:3, 3] + self.translation
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "ssmpc.registration",
            "rotation": self.rotation.tolist(),
            "translation_mm": self.translation.tolist(),
            "fre_mm": self.fre_mm,
            "max_residual_mm": self.max_residual_mm,
            "n_points": self.n_points,
        }


def fit_registration(tracker: np.ndarray, robot: np.ndarray) -> Registration:
    """The rigid transform that maps ``tracker`` points (n, 3) onto ``robot`` points (n, 3)."""
    a, b = np.asarray(tracker, float), np.asarray(robot, float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(
            f"the points must be two (n, 3) arrays of the same n; received {a.shape} and {b.shape}"
        )
    if a.shape[0] < 3 or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"a registration needs at least 3 finite point pairs; received {a.shape[0]}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    spread = np.linalg.svd(a - ca, compute_uv=False)  # the points' extent along their principal axes
    if spread[0] == 0 or spread[1] / spread[0] < MIN_SPREAD_RATIO:
        raise ValueError(
            "the tracker points lie (nearly) on one line: their second principal extent is "
            f"{spread[1] / spread[0] if spread[0] else 0:.3g} of the first (at least {MIN_SPREAD_RATIO:g} "
            "needed); the rotation about that line is undefined, spread the points out"
        )
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    translation = cb - rotation @ ca
    residual = np.linalg.norm(a @ rotation.T + translation - b, axis=1)
    return Registration(
        rotation,
        translation,
        float(np.sqrt(np.mean(residual**2))),
        float(residual.max()),
        int(a.shape[0]),
    )


def read_registration_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The ``tracker_*`` and ``robot_*`` columns of a CSV file (see the module notes)."""
    import csv

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`--points`: no file at {path}")
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(
                f"{path}: columns {missing} are missing; expected {list(COLUMNS)}, received "
                f"{reader.fieldnames}"
            )
        rows = []
        for number, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in COLUMNS])
            except (TypeError, ValueError) as error:
                raise ValueError(f"{path}: line {number}: every column must be a number ({error})") from error
    values = np.array(rows).reshape(-1, 6)
    return values[:, :3], values[:, 3:]


def load_registration(path: str | Path) -> Registration:
    """A registration file written by ``ssmpc rig register`` (checked: a proper rotation)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`tracker.registration`: no registration file at {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        rotation = np.asarray(data["rotation"], float)
        translation = np.asarray(data["translation_mm"], float)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path}: not a registration file ({error})") from error
    proper = (
        rotation.shape == (3, 3)
        and translation.shape == (3,)
        and np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
        and math.isclose(float(np.linalg.det(rotation)), 1.0, abs_tol=1e-6)
    )
    if not proper:
        raise ValueError(f"{path}: `rotation` must be a 3x3 rotation matrix and `translation_mm` 3 numbers")
    return Registration(
        rotation,
        translation,
        float(data.get("fre_mm", float("nan"))),
        float(data.get("max_residual_mm", float("nan"))),
        int(data.get("n_points", 0)),
    )
