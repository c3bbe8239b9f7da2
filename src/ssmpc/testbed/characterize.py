"""Characterise a design from simulated decays, and real decays, with the same analysis code.

Simulated decays are analysed relative to the rest pose, from the end of the release
transient (:data:`RELEASE_TRANSIENT_S`), and with the rest tip axis as the axial direction
(the manipulator sags under transverse gravity, so world x is not its axis
at rest); the real records are already relative to equilibrium with x along the axis.
"""

from __future__ import annotations

import itertools
import os
import time as _time
from typing import Any

import numpy as np

from ssmpc.analysis import (
    analyse_decay,
    frame_noise_estimate_mm,
    orientation_noise_estimate_rad,
    orientation_noise_rad,
    summarize_decays,
)
from ssmpc.analysis.noise import REAL_QUATERNION_QUANTUM
from ssmpc.datasets import read_real_npz, read_trajectories
from ssmpc.testbed.design import Design, resolve_design
from ssmpc.testbed.plant import TestbedPlant
from ssmpc.testbed.protocols import ProtocolConfig, collect_decays

__all__ = [
    "characterize_design",
    "characterize_real",
    "gravity_sag",
    "rest_orientation_noise_rad",
    "tip_range",
    "SUMMARY_KEYS",
]

SUMMARY_KEYS = ("first_mode_hz", "damping_ratio", "settling_time_s", "axial_range_mm")
#: Decays released by the cables are analysed from 0.1 s after the release command: the lead
#: screws take ~60-70 ms to drop the tension and the tracker lags 30 ms. Decays released by hand
#: (the default, like the real records, which start ~33 ms after release) are analysed whole.
RELEASE_TRANSIENT_S = 0.1


def _release_transient_s(decay: Any) -> float:
    return RELEASE_TRANSIENT_S if decay.metadata.get("release", "cables") == "cables" else 0.0


def gravity_sag(design: Design | str) -> dict[str, Any]:
    """Rest tip position with and without gravity: sag magnitude (mm) and its unit direction."""
    design = resolve_design(design)
    with_g = TestbedPlant(design, sensor_noise_mm=0.0).true_measurement()[:3]
    without = TestbedPlant(design, sensor_noise_mm=0.0, gravity=(0.0, 0.0, 0.0)).true_measurement()[:3]
    sag = with_g - without
    norm = float(np.linalg.norm(sag))
    return {
        "gravity_sag_mm": norm,
        "gravity_sag_direction": (sag / norm if norm > 0 else sag).tolist(),
        "rest_tip_mm": with_g.tolist(),
    }


def tip_range(design: Design | str, hold_s: float = 1.2) -> dict[str, Any]:
    """Workspace size under the tension limits: largest distance between the static tip positions
    at the eight extreme pulls (each cable alone at maximum, and the four diagonal pairs)."""
    design = resolve_design(design)
    plant = TestbedPlant(design, sensor_noise_mm=0.0, dropout_probability=0.0)
    lo, hi = plant.input_lower, plant.input_upper
    commands = []
    for k in range(4):
        commands.append(np.where(np.arange(4) == k, hi, lo))
    for a, b in itertools.product((0, 1), (2, 3)):
        commands.append(np.where(np.isin(np.arange(4), (a, b)), hi, lo))
    points = []
    for command in commands:
        plant.reset()
        plant.settle(command, hold_s, damping_scale=8.0)
        plant.settle(command, 0.3)
        points.append(plant.true_measurement()[:3])
    points = np.array(points)
    diameter = max(float(np.linalg.norm(p - q)) for p, q in itertools.combinations(points, 2))
    return {"tip_range_mm": diameter, "extreme_tip_mm": points.tolist()}


def _matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3), w >= 0 (Shepperd's method)."""
    R = np.asarray(rotation, dtype=float)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q, dtype=float)
    return q if q[0] >= 0 else -q


def rest_orientation_noise_rad(design: Design | str, seed: int = 0, frames: int = 200) -> float:
    """Orientation noise (rad per axis) of the simulated tracker's frames at rest, estimated from
    their quaternions by :func:`~ssmpc.analysis.orientation_noise_rad` (as on the real records)."""
    design = resolve_design(design)
    plant = TestbedPlant(design, seed=seed, dropout_probability=0.0)
    plant.reset(seed=seed)
    quaternions = []
    for _ in range(int(frames)):
        plant.step(plant.input_lower)
        quaternions.append(_matrix_to_quaternion(plant.tracker.get_frame()[3][0][:3, :3]))
    return orientation_noise_rad(np.array(quaternions))


def characterize_design(
    design: Design | str, seed: int = 0, n_decays: int = 6, progress: bool = False
) -> dict[str, Any]:
    """Measured figures of a design: first mode, damping, settling, axial range, sag, range, RTF,
    and the tracker noise per tip axis (``frame_noise_mm``, see :mod:`ssmpc.analysis.noise`)."""
    design = resolve_design(design)
    rest_plant = TestbedPlant(design, sensor_noise_mm=0.0)
    rest, axis = rest_plant.true_measurement()[:3], rest_plant.tip_rotation()[:, 0]
    config = ProtocolConfig(n_decays=n_decays, decay_duration_s=2.5)
    start = _time.perf_counter()
    decays = collect_decays(design, seed, config, progress=progress)
    wall = _time.perf_counter() - start
    simulated = n_decays * (config.hold_s + config.decay_duration_s)
    analyses = [
        analyse_decay(d, equilibrium=rest, axial_direction=axis, start_s=_release_transient_s(d))
        for d in decays
    ]
    summary = summarize_decays(analyses)
    out: dict[str, Any] = {"source": "simulated", "design": design.name}
    out.update({key: summary[key] for key in SUMMARY_KEYS})
    out.update(gravity_sag(design))
    out.update(tip_range(design))
    out["realtime_factor"] = simulated / wall
    out["n_decays"] = n_decays
    held = [float(np.linalg.norm(np.subtract(d.metadata["held_tip_mm"], rest))) for d in decays]
    out["held_deflection_mm_range"] = [min(held), max(held)]
    for key in SUMMARY_KEYS:
        out[f"{key}_range"] = summary[f"{key}_range"]
    out["frame_noise_mm"] = frame_noise_estimate_mm(decays).tolist()
    out["orientation_noise_mrad"] = 1e3 * rest_orientation_noise_rad(design, seed)
    return out


def characterize_real(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The same figures, where measurable, from a real decays file (NPZ layout or ssmpc HDF5)."""
    text = os.fspath(path)
    decays = read_real_npz(text) if text.lower().endswith(".npz") else read_trajectories(text)
    if not decays:
        raise ValueError(f"{text}: holds no decays")
    analyses = [analyse_decay(d) for d in decays]
    summary = summarize_decays(analyses)
    out: dict[str, Any] = {"source": "real", "path": text}
    out.update({key: summary[key] for key in SUMMARY_KEYS})
    out["n_decays"] = len(analyses)
    out["initial_deflection_mm_range"] = summary["initial_deflection_mm_range"]
    for key in SUMMARY_KEYS:
        out[f"{key}_range"] = summary[f"{key}_range"]
    # the noise from the tracker's own frames: the NPZ logs hold each frame ~25 times at 1 kHz, and
    # resampling them interpolates between frames, which smooths the noise
    frames = read_real_npz(text, resample=False) if text.lower().endswith(".npz") else decays
    out["frame_noise_mm"] = frame_noise_estimate_mm(frames).tolist()
    if text.lower().endswith(".npz"):  # the logged quaternions are rounded to 1e-4
        poses = read_real_npz(text, channels="pose", resample=False)
        out["orientation_noise_mrad"] = 1e3 * orientation_noise_estimate_rad(
            poses, quantum=REAL_QUATERNION_QUANTUM
        )
    return out
