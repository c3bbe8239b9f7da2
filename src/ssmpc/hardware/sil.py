"""Software in the loop: the MuJoCo testbed in a separate process at wall-clock rate.

:class:`SILRig` starts a server process (``multiprocessing``, spawn; two pipes, nothing on the
network) that runs :class:`~ssmpc.hardware.interface.TestbedRig` paced by the monotonic clock:
at ``t_k + command_phase * dt`` it latches the newest command it has received (like a motor
controller polling its bus), simulates the period ``[t_k, t_k+1]`` and publishes frame ``k+1`` at
``t_k+1``. A command that arrives after the latch acts one period later, as on hardware. The
client side is a :class:`SILTracker` (a reader thread stamps each frame with the host's receive
time) and a :class:`SILActuator`; the frames carry the true tip (``SimulatedPlant``), which the
closed loop only logs. ``safe_stop`` goes on a separate pipe (a safe line, with its own lock, so a
stop never waits for a command's send); the server applies it at once, after any command of the same
period, and records it (``server_events``), so tests can check when the safe command arrived.

Like a motor drive, the server has its own **command timeout** (``sil.command_timeout_s``, 0.25 s
by default): once it has received a command, a gap longer than that puts it in its safe state (the
lower bounds, the pretension) and records a ``"timeout"`` event. This is the last line of defence
that does not depend on the client's Python process: a frozen interpreter, SIGSTOP, SIGKILL or a
segfault of the loop all end there. Frame numbers count the server's periods: when the
simulation falls behind the wall clock, the lost periods are skipped and the numbers jump by them,
so the client's frame-number clock stays the wall clock.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from ssmpc.hardware.interface import TrackerFrame

__all__ = ["SILRig", "SILTracker", "SILActuator"]


def _sleep_until(deadline: float) -> None:
    """Sleep to 1 ms before ``deadline``, then spin (a sleep can wake up late by about that much)."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        time.sleep(left - 0.001 if left > 0.0015 else 0)


def _serve(
    design: Any,
    seed: int,
    noise: float | None,
    phase: float,
    priority: int,
    command_timeout: float,
    frames: Any,
    commands: Any,
    safe: Any,
) -> None:
    from ssmpc.hardware.interface import TestbedRig
    from ssmpc.hardware.realtime import realtime_priority
    from ssmpc.testbed import TestbedPlant

    with realtime_priority(priority):
        _serve_loop(
            TestbedRig, TestbedPlant, design, seed, noise, phase, command_timeout, frames, commands, safe
        )


def _serve_loop(
    TestbedRig: Any,
    TestbedPlant: Any,
    design: Any,
    seed: int,
    noise: float | None,
    phase: float,
    command_timeout: float,
    frames: Any,
    commands: Any,
    safe: Any,
) -> None:

    rig = TestbedRig(TestbedPlant(design, seed=seed, sensor_noise_mm=noise))
    rig.configure(seed)
    dt = rig.sample_period
    command = rig.input_lower.copy()
    frames.send(
        ("info", rig.measurement_names, rig.input_names, rig.input_lower, rig.input_upper, dt, rig.latency_s)
    )
    start = time.monotonic()
    k = 0
    lost = 0  # periods skipped when the simulation fell behind (the frame numbers jump by them)
    last_command: float | None = None  # the drive's command timeout is armed by the first command
    timed_out = False
    while True:
        frame = rig._frame
        frames.send(
            (
                "frame",
                frame.frame_number + lost,
                frame.timestamp,
                frame.measurement,
                frame.true_measurement,
                rig.feedback(),
            )
        )
        _sleep_until(start + (k + phase) * dt)
        while commands.poll():
            message = commands.recv()
            if message[0] == "stop":
                frames.send(("stopped",))
                return
            if message[0] == "command":
                command = np.asarray(message[1], float)
                last_command, timed_out = time.monotonic(), False
        while safe.poll():  # the safe line: read after the commands, so it wins over any of them
            command = np.asarray(safe.recv()[1], float)
            frames.send(("event", "safe", time.monotonic()))
            last_command, timed_out = None, False  # in its safe state: nothing to time out
        now = time.monotonic()
        if last_command is not None and not timed_out and now - last_command > command_timeout:
            command, timed_out = rig.input_lower.copy(), True  # the drive's own safe state
            frames.send(("event", "timeout", now))
        rig.send(command)
        k += 1
        late = time.monotonic() - (start + k * dt)
        if late > dt:  # the simulation fell behind the wall clock: skip the lost slots
            skip = int(late // dt)
            start += skip * dt
            lost += skip
        _sleep_until(start + k * dt)


class SILTracker:
    """Frames from the SIL server (stamped on receipt); see :class:`~ssmpc.hardware.interface.Tracker`."""

    def __init__(self, rig: SILRig) -> None:
        self.rig = rig
        self.measurement_names = rig.measurement_names
        self._frames: deque[TrackerFrame] = deque(maxlen=64)
        self._ready = threading.Condition()

    def configure(self) -> None:
        self.rig.start()

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        self.rig.close()

    def _receive(self, frame: TrackerFrame) -> None:
        with self._ready:
            self._frames.append(frame)
            self._ready.notify_all()

    def wait_frames(self, after: int, timeout: float) -> list[TrackerFrame]:
        deadline = time.monotonic() + timeout
        with self._ready:
            while not self._frames or self._frames[-1].frame_number <= after:
                left = deadline - time.monotonic()
                if left <= 0 or not self.rig.running:
                    return []
                self._ready.wait(left)
            return [f for f in self._frames if f.frame_number > after]


class SILActuator:
    """Commands to the SIL server; see :class:`~ssmpc.hardware.interface.Actuator`."""

    def __init__(self, rig: SILRig) -> None:
        self.rig = rig
        self.input_names = rig.input_names
        self.input_lower, self.input_upper = rig.input_lower, rig.input_upper
        self._lock = threading.Lock()  # the command line
        self._safe_lock = threading.Lock()  # the safe line (never held by a command's send)
        self.latest_feedback: np.ndarray | None = None

    def configure(self) -> None:
        self.rig.start()

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        pass

    def send(self, command: np.ndarray) -> np.ndarray:
        command = np.clip(np.asarray(command, float), self.input_lower, self.input_upper)
        with self._lock:
            self.rig.commands.send(("command", command))
        return command

    def feedback(self) -> np.ndarray | None:
        return self.latest_feedback

    def safe_stop(self, command: np.ndarray) -> None:
        """The safe command on its own line: a signal handler that interrupts a command's send never
        waits for that send's lock. (A stop that interrupts a stop on this thread leaves the outer
        one to finish.)"""
        if not self.rig.running:
            return
        if not self._safe_lock.acquire(timeout=0.05):
            raise OSError("the SIL safe line is busy (another stop is being sent)")
        try:
            self.rig.safe_line.send(("safe", np.asarray(command, float)))
        finally:
            self._safe_lock.release()


class SILRig:
    """The testbed served from another process at wall-clock rate (see the module notes).

    It runs in wall-clock time only (``wallclock_only``): its server does not wait for commands.

    ``SILRig(config)`` takes a :class:`~ssmpc.hardware.config.HardwareConfig` (its ``[sil]``
    table: ``design``, ``seed``, ``sensor_noise_mm``, ``command_phase``, ``realtime_priority``: the
    server under SCHED_FIFO, see :mod:`ssmpc.hardware.realtime`; ``command_timeout_s``: the drive's
    own timeout) or keywords.
    """

    def __init__(
        self,
        config: Any = None,
        design: Any = "diamond_70A",
        seed: int = 0,
        sensor_noise_mm: float | None = None,
        command_phase: float = 0.5,
        realtime_priority: int = 0,
        command_timeout_s: float = 0.25,
    ) -> None:
        from ssmpc.hardware.realtime import check_priority

        sil = dict(getattr(config, "sil", None) or {})
        self.realtime_priority = check_priority(
            sil.get("realtime_priority", realtime_priority), "sil.realtime_priority"
        )
        self.design = sil.get("design", design)
        self.seed = int(sil.get("seed", seed))
        self.sensor_noise_mm = sil.get("sensor_noise_mm", sensor_noise_mm)
        self.command_phase = float(sil.get("command_phase", command_phase))
        self.command_timeout_s = float(sil.get("command_timeout_s", command_timeout_s))
        if not self.command_timeout_s > 0:
            raise ValueError(
                f"`sil.command_timeout_s` must be a positive number of s; received {self.command_timeout_s!r}"
            )
        if not 0 < self.command_phase < 1:
            raise ValueError(f"`sil.command_phase` must be in (0, 1); received {self.command_phase!r}")
        from ssmpc.testbed import TestbedPlant
        from ssmpc.testbed.design import resolve_design

        resolved = resolve_design(self.design)
        self.measurement_names = tuple(TestbedPlant.measurement_names)
        self.input_names = tuple(TestbedPlant.input_names)
        self.input_lower = np.full(4, resolved.actuation.pretension_n)
        self.input_upper = np.full(4, resolved.actuation.max_tension_n)
        self.sample_period = 1.0 / resolved.sensor.rate_hz
        tracker_table = getattr(config, "tracker", None)
        if tracker_table is not None and tuple(tracker_table["channels"]) != self.measurement_names:
            raise ValueError(
                f"`tracker.channels` of a SIL rig must be the testbed's {list(self.measurement_names)} "
                f"(or left out); received {list(tracker_table['channels'])}"
            )
        rig_table = getattr(config, "rig", None)
        if rig_table is not None and abs(float(rig_table["sample_rate_hz"]) - resolved.sensor.rate_hz) > 1e-9:
            raise ValueError(
                f"`rig.sample_rate_hz` must be the SIL design's tracker rate {resolved.sensor.rate_hz:g} Hz "
                f"(`sil.design` = {self.design!r}); received {rig_table['sample_rate_hz']!r}"
            )
        self.latency_s = float(resolved.sensor.latency_s)
        self.tracker = SILTracker(self)
        self.actuator = SILActuator(self)
        self.wallclock_only = True
        self.server_events: list[tuple[str, float]] = []
        self.running = False
        self._process: Any = None

    def start(self, timeout: float = 60.0) -> None:
        """Start the server (once) and wait for its first frame."""
        if self._process is not None:
            return
        with self.tracker._ready:  # a restarted server numbers its frames from 1 again
            self.tracker._frames.clear()
        self.server_events = []
        context = mp.get_context("spawn")
        frames_in, frames_out = context.Pipe(duplex=False)
        commands_in, self.commands = context.Pipe(duplex=False)
        safe_in, self.safe_line = context.Pipe(duplex=False)
        self._frames_in = frames_in
        self._process = context.Process(
            target=_serve,
            args=(
                self.design,
                self.seed,
                self.sensor_noise_mm,
                self.command_phase,
                self.realtime_priority,
                self.command_timeout_s,
                frames_out,
                commands_in,
                safe_in,
            ),
            daemon=True,
            name="ssmpc-sil",
        )
        self._process.start()
        frames_out.close()
        commands_in.close()
        safe_in.close()
        if not frames_in.poll(timeout):
            self.close()
            raise RuntimeError(f"the SIL server did not start within {timeout:g} s")
        try:
            message = frames_in.recv()
        except (EOFError, OSError) as error:
            self.close()
            raise RuntimeError(
                "the SIL server exited while it started (its error is printed above)"
            ) from error
        if message[0] != "info":
            raise RuntimeError(f"the SIL server sent {message[0]!r} before its info")
        self.running = True
        self._reader = threading.Thread(target=self._read, name="ssmpc-sil-reader", daemon=True)
        self._reader.start()
        self.tracker.wait_frames(0, timeout)

    def _read(self) -> None:
        try:
            while True:
                message = self._frames_in.recv()
                now = time.monotonic()
                if message[0] == "frame":
                    _, number, stamp, z, truth, feedback = message
                    self.actuator.latest_feedback = feedback
                    self.tracker._receive(TrackerFrame(now, stamp, number, z, 1.0, truth))
                elif message[0] == "event":
                    self.server_events.append((message[1], message[2]))
                elif message[0] == "stopped":
                    break
        except (EOFError, OSError):
            pass
        self.running = False
        with self.tracker._ready:
            self.tracker._ready.notify_all()

    def close(self) -> None:
        """Stop the server (after the safe command it has been sent, if any)."""
        process, self._process = self._process, None
        if process is None:
            return
        try:
            with self.actuator._lock:
                self.commands.send(("stop",))
        except (OSError, ValueError):
            pass
        process.join(timeout=5.0)
        if process.is_alive():
            process.terminate()
            process.join(timeout=5.0)
        if getattr(self, "_reader", None) is not None:
            self._reader.join(timeout=2.0)
        self.running = False
