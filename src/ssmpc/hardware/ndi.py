"""An NDI Aurora tracker on scikit-surgerynditracker (``pip install -e ".[hardware]"``).

A polling thread calls ``get_frame()`` at ``tracker.poll_hz`` (faster than the tracker's rate) and
keeps each *new* frame: a frame whose tracker frame number equals the previous one is a repeat
(counted in ``repeated_frames``, never handed out). **The tracker's own frame counter is the
clock**: a frame is numbered ``(raw - first) / frame_number_step + 1`` from the device's frame
number (``frame_number_step``: how much it advances per sample period), so a frame the tracker
measured but the host never saw is a gap in the numbers, not a shift of the schedule; its
timestamp is the same counter in seconds (``number / sample_rate_hz``), and the host's monotonic
receive time is ``host_time``. The tool ``tracker.tool`` gives the channels: ``tip_*`` = the tool
position (mm), ``tip2_*`` = ``spacing_mm`` behind it along the tool's ``axis`` (z for an Aurora
5-DOF coil). The rest *position* of the tip is subtracted from both points, so ``tip - tip2`` is
still the coil's direction (``rest_pose = "first"``: the mean tip of the first ``rest_frames``
valid frames after ``activate``, refused when the tip moved more than ``rest_still_mm`` meanwhile;
3 numbers: that position; ``"none"``); it is kept in :attr:`rest` (the collection and the logs
record it). A missing tool (NaN matrix), a quality figure (RMS error, mm) above ``max_error_mm``
or NaN -> a dropped frame (NaN measurement). ``tracker.registration`` (a file of ``ssmpc rig
register``, :mod:`ssmpc.hardware.registration`) maps every pose into the robot's frame first;
``tracker.tissue_tool`` adds the tissue coil's position to each frame (``tissue_position``).
``kind = "dummy"`` opens scikit-surgerynditracker's dummy tracker (no hardware, NaN poses).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np

from ssmpc.hardware.config import HardwareConfig
from ssmpc.hardware.interface import TrackerFrame

__all__ = ["NDIAuroraTracker"]

_AXES = {"x": 0, "y": 1, "z": 2}


class NDIAuroraTracker:
    """A :class:`~ssmpc.hardware.interface.Tracker` on an NDI device (see the module notes).

    ``device``: an object with ``get_frame()`` (and optionally ``start_tracking``,
    ``stop_tracking``, ``close``) like ``sksurgerynditracker.nditracker.NDITracker`` (tests pass
    a replay of recorded poses); by default ``configure`` opens one from the ``[tracker]`` table.
    """

    def __init__(self, config: HardwareConfig, device: Any = None) -> None:
        self.config = config
        table = config.tracker
        self.measurement_names = tuple(table["channels"])
        self.tool = int(table["tool"])
        self.max_error_mm = float(table["max_error_mm"])
        self.spacing_mm = float(table["spacing_mm"])
        self.axis = _AXES[table["axis"]]
        self.poll_s = 1.0 / float(table["poll_hz"])
        self.frame_number_step = int(table["frame_number_step"])
        self.rest_still_mm = float(table["rest_still_mm"])
        self.sample_period = config.sample_period
        self._first_raw: int | None = None
        self.tissue_tool = table["tissue_tool"]
        self.registration = None
        if table["registration"] is not None:
            from ssmpc.hardware.registration import load_registration

            self.registration = load_registration(table["registration"])
        self.device = device
        self._owns_device = device is None
        self._frames: deque[TrackerFrame] = deque(maxlen=256)
        self._ready = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_raw: Any = None
        self._count = 0
        self.repeated_frames = 0
        self.dropped_frames = 0
        self.error: BaseException | None = None
        #: the rest position of the tip (mm, tracker frame) subtracted from both points
        self.rest = np.zeros(3)
        self._index = [
            ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z").index(c) for c in self.measurement_names
        ]

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        if self.device is not None:
            return
        try:
            from sksurgerynditracker.nditracker import NDITracker
        except ImportError as error:  # pragma: no cover - exercised only without the extra
            raise ImportError(
                'the Aurora tracker needs scikit-surgerynditracker: pip install -e ".[hardware]"'
            ) from error
        table = self.config.tracker
        if table["kind"] == "dummy":
            self.device = NDITracker({"tracker type": "dummy", "romfiles": []})
            self.device._tool_descriptors.append({"description": "dummy", "port handle": None})
        else:
            self.device = NDITracker({"tracker type": "aurora", "serial port": table["port"]})

    def activate(self) -> None:
        if self.config.tracker["kind"] != "dummy" and hasattr(self.device, "start_tracking"):
            self.device.start_tracking()
        rest = self.config.tracker["rest_pose"]
        if isinstance(rest, list):
            self.rest = np.asarray(rest, float)
        self._stop.clear()
        self._thread = threading.Thread(target=self._poll, name="ssmpc-ndi-poll", daemon=True)
        self._thread.start()
        if rest == "first":
            count = int(self.config.tracker["rest_frames"])
            rest_pose = self._rest_from_frames(count, float(self.config.runtime["first_frame_s"]))
            with self._ready:  # the frames of the rest pose are not handed out
                self.rest = rest_pose
                self._frames.clear()

    def _rest_from_frames(self, count: int, timeout: float = 5.0) -> np.ndarray:
        """The mean tip position of ``count`` valid frames (the rest is 0 while they come)."""
        deadline = time.monotonic() + timeout
        rows: list[np.ndarray] = []
        after = 0
        while len(rows) < count:
            frames = self.wait_frames(after, max(0.0, deadline - time.monotonic()))
            if not frames:
                raise RuntimeError(
                    f"`tracker.rest_pose` = 'first': only {len(rows)} valid frames of {count} within "
                    f"{timeout:g} s (is the tool `tracker.tool` = {self.tool} in the field?)"
                )
            after = frames[-1].frame_number
            rows += [f.raw_position for f in frames if f.valid and f.raw_position is not None]
        tips = np.array(rows[:count])
        mean = tips.mean(axis=0)
        moved = float(np.max(np.linalg.norm(tips - mean, axis=1)))
        if moved > self.rest_still_mm:
            raise RuntimeError(
                f"`tracker.rest_pose` = 'first': the tip moved {moved:.2f} mm while the rest pose was "
                f"taken, more than `tracker.rest_still_mm` = {self.rest_still_mm:g}; wait until it is still"
            )
        return mean

    def deactivate(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.device is not None and self._owns_device:
            if self.config.tracker["kind"] != "dummy" and hasattr(self.device, "stop_tracking"):
                self.device.stop_tracking()
            if hasattr(self.device, "close"):
                self.device.close()
            self.device = None

    # ------------------------------------------------------------------ frames
    def measurement_of(self, matrix: Any, quality: Any) -> np.ndarray:
        """The channels of one tool pose (4x4, mm) minus the tip's rest position (both points, so the
        coil direction is kept); NaN if missing or poor."""
        matrix = np.asarray(matrix, float)
        q = float(quality) if quality is not None else float("nan")
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix[:3])) or not q <= self.max_error_mm:
            return np.full(len(self.measurement_names), np.nan)
        tip = matrix[:3, 3] - self.rest
        tip2 = tip - self.spacing_mm * matrix[:3, self.axis]
        return np.concatenate([tip, tip2])[self._index]

    def _poll(self) -> None:
        while not self._stop.is_set():
            try:
                _, stamps, numbers, tracking, quality = self.device.get_frame()
                tissue = None if self.tissue_tool is None else self._registered(tracking[self.tissue_tool])
                self._accept(
                    stamps[self.tool],
                    numbers[self.tool],
                    self._registered(tracking[self.tool]),
                    quality[self.tool],
                    tissue,
                )
            except BaseException as error:  # a dead device: stop handing out frames (the loop stops)
                self.error = error
                with self._ready:
                    self._ready.notify_all()
                return
            self._stop.wait(self.poll_s)

    def _registered(self, matrix: Any) -> Any:
        """A tool pose in the robot's frame (``tracker.registration``), as it is without one."""
        pose = np.asarray(matrix, float)
        if self.registration is None or pose.shape != (4, 4) or not np.all(np.isfinite(pose[:3])):
            return matrix
        return self.registration.apply(pose)

    def _accept(self, stamp: Any, number: Any, matrix: Any, quality: Any, tissue: Any = None) -> None:
        raw = int(number)
        if self._last_raw is not None and raw <= self._last_raw:
            self.repeated_frames += 1  # the same frame again (or an older one): never handed out
            return
        self._last_raw = raw
        if self._first_raw is None:
            self._first_raw = raw
        measurement = self.measurement_of(matrix, quality)
        self.dropped_frames += int(not np.all(np.isfinite(measurement)))
        counted = (raw - self._first_raw) // self.frame_number_step + 1  # the tracker's clock
        with self._ready:
            if self._frames and counted <= self._frames[-1].frame_number:
                return  # within one sample period of the last frame: not a new sample
            self._count = counted
            tip = np.asarray(matrix, float)[:3, 3] if np.shape(matrix) == (4, 4) else np.full(3, np.nan)
            frame = TrackerFrame(
                time.monotonic(),
                (counted - 1) * self.sample_period,
                counted,
                measurement,
                float(quality or np.nan),
                raw_position=tip.copy(),  # the rest pose is taken from these
                tissue_position=None
                if tissue is None or np.shape(tissue) != (4, 4)
                else np.asarray(tissue, float)[:3, 3].copy(),
            )
            self._frames.append(frame)
            self._ready.notify_all()

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        deadline = time.monotonic() + timeout
        with self._ready:
            while not self._frames or self._frames[-1].frame_number <= after:
                left = deadline - time.monotonic()
                if self.error is not None:
                    raise RuntimeError(f"the NDI tracker failed: {self.error}") from self.error
                if left <= 0:
                    return []
                self._ready.wait(left)
            return [f for f in self._frames if f.frame_number > after]
