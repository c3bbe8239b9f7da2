"""Motor commands over CAN with python-can (``pip install -e ".[hardware]"``); frames are data.

**Command frames.** Each model input maps to one frame (``[[actuator.motors]]`` of the rig
configuration): ``dlc`` bytes starting from ``template`` (fixed bytes, zero-padded), the value
``offset + scale * command`` packed with ``format`` (width, signedness and endianness as a
``struct`` code, e.g. ``"<h"``: a little-endian int16, rounded) at byte ``value_offset``, and an
optional rolling counter at ``counter_offset`` that every command the loop sends advances (modulo
``counter_modulo``), on ``arbitration_id`` (29-bit with ``extended_id``). E.g. the common "command
code at byte 0, value at bytes 4-5 of an 8-byte frame" is ``template = [0xA1], value_offset = 4,
dlc = 8``. The configuration refuses bounds whose raw values a format cannot hold, so nothing
saturates silently. The command applied is the packed value decoded back (what the drive
receives). ``activate`` sends the optional ``enable_payload`` on ``enable_id``.

**Periodic resend** (``actuator.resend_period_s`` > 0): each motor's latest frame is repeated by
python-can's cyclic task (``bus.send_periodic``; kernel-side on SocketCAN's broadcast manager,
a thread on other interfaces) and updated in place by every command. A drive that supervises the
rolling counter (or its own command timeout, which every drive used this way should have set:
the last line of defence that does not depend on this process) goes to its safe state when the
counter stops advancing: a frozen, stopped or killed loop.

**Feedback and faults.** A receive thread reads the bus: ``[[actuator.feedback]]`` frames (a
drive's reply, e.g. a load cell) are decoded into :meth:`CANActuator.feedback`; an error frame or
a bus that leaves the error-active state (error-passive, bus-off) is a fault: the next ``send``
raises, so the loop ends in the safe stop. ``safe_stop`` stops the cyclic tasks, sends the safe
command, then the optional ``disable_payload``. Tests run on python-can's ``virtual`` bus.
"""

from __future__ import annotations

import struct
import threading
from typing import Any

import numpy as np

from ssmpc.hardware.config import FeedbackMapping, HardwareConfig, MotorMapping

__all__ = ["CANActuator", "encode_command", "decode_payload", "decode_feedback"]

_INTEGER = {"h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1), "i": (-(2**31), 2**31 - 1)}


def _can() -> Any:
    try:
        import can
    except ImportError as error:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            'the CAN actuator needs python-can: pip install -e ".[hardware]" (or pip install python-can)'
        ) from error
    return can


def _template(motor: MotorMapping) -> bytearray:
    frame = bytearray(motor.dlc)
    frame[: len(motor.template)] = bytes(motor.template)
    return frame


def encode_command(motor: MotorMapping, value: float, counter: int = 0) -> bytes:
    """The payload of one motor's frame for ``value`` (the model input's unit, e.g. N)."""
    raw = motor.offset + motor.scale * float(value)
    kind = motor.format[-1]
    if kind in _INTEGER:
        low, high = _INTEGER[kind]
        raw = int(round(raw))
        if not low <= raw <= high:
            raise ValueError(
                f"the command {value!r} of `{motor.input}` maps to the raw value {raw}, outside what format "
                f"{motor.format!r} holds ([{low}, {high}])"
            )
    frame = _template(motor)
    size = struct.calcsize(motor.format)
    frame[motor.value_offset : motor.value_offset + size] = struct.pack(motor.format, raw)
    if motor.counter_offset is not None:
        frame[motor.counter_offset] = counter % motor.counter_modulo
    return bytes(frame)


def decode_payload(motor: MotorMapping, payload: bytes) -> float:
    """The command a payload carries (inverse of :func:`encode_command` up to its rounding)."""
    size = struct.calcsize(motor.format)
    (raw,) = struct.unpack(motor.format, bytes(payload[motor.value_offset : motor.value_offset + size]))
    return (float(raw) - motor.offset) / motor.scale


def decode_feedback(mapping: FeedbackMapping, payload: bytes) -> float:
    """The feedback value of a drive's reply frame."""
    size = struct.calcsize(mapping.format)
    data = bytes(payload[mapping.value_offset : mapping.value_offset + size])
    if len(data) != size:
        return float("nan")
    (raw,) = struct.unpack(mapping.format, data)
    return (float(raw) - mapping.offset) / mapping.scale


class CANActuator:
    """An :class:`~ssmpc.hardware.interface.Actuator` on a python-can bus (see the module notes).

    ``bus``: an open ``can.BusABC`` (tests); by default ``configure`` opens
    ``can.Bus(interface, channel, bitrate)`` from the ``[actuator]`` table.
    """

    def __init__(self, config: HardwareConfig, bus: Any = None, send_timeout_s: float = 0.005) -> None:
        if not config.motors:
            raise ValueError(f"{config.source}: `[[actuator.motors]]` must map every model input to a CAN id")
        self.config = config
        self.motors = config.motors
        self.input_names = config.input_names
        self.input_lower = np.asarray(config.safety["lower"], float)
        self.input_upper = np.asarray(config.safety["upper"], float)
        self.bus = bus
        self.send_timeout_s = float(send_timeout_s)
        self.resend_period_s = float(config.actuator["resend_period_s"])
        self._lock = threading.Lock()
        self._owns_bus = bus is None
        self.last_applied: np.ndarray | None = None
        self.counter = 0
        self.fault: str | None = None
        self.error_frames = 0
        self._tasks: list[Any] = []
        self._feedback = np.full(len(self.motors), np.nan)
        self._feedback_index: dict[tuple[int, bool], list[FeedbackMapping]] = {}
        for mapping in config.feedback:  # one reply frame may carry several inputs' values
            self._feedback_index.setdefault((mapping.arbitration_id, mapping.extended_id), []).append(mapping)
        self._stopped = False  # latched by safe_stop: nothing but safe frames until activate
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None

    def configure(self) -> None:
        can = _can()
        if self.bus is None:
            table = self.config.actuator
            self.bus = can.Bus(
                interface=table["interface"], channel=table["channel"], bitrate=table["bitrate"]
            )

    def _message(self, arbitration_id: int, data: bytes, extended: bool = False) -> Any:
        return _can().Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended)

    def activate(self) -> None:
        table = self.config.actuator
        self.fault, self.counter, self._stopped = None, 0, False
        self._stop.clear()
        self._reader = threading.Thread(target=self._read, name="ssmpc-can-reader", daemon=True)
        self._reader.start()
        if table["enable_id"] is not None:
            message = self._message(
                table["enable_id"], bytes(table["enable_payload"]), table["enable_extended_id"]
            )
            self.bus.send(message, self.send_timeout_s)

    # ------------------------------------------------------------------ the bus's side
    def _read(self) -> None:
        """Decode feedback frames; an error frame or a bus that is not error-active is a fault."""
        can = _can()
        while not self._stop.is_set():
            try:
                message = self.bus.recv(0.02)
            except Exception as error:  # a dead interface: a fault, the loop stops
                self.fault = f"the CAN bus failed ({error})"
                return
            state = getattr(self.bus, "state", None)
            if state is not None and state != can.BusState.ACTIVE and self.fault is None:
                self.fault = f"the CAN bus left the error-active state ({state.name})"
            if message is None:
                continue
            if message.is_error_frame:
                self.error_frames += 1
                self.fault = self.fault or f"a CAN error frame (id {message.arbitration_id:#x})"
                continue
            for mapping in self._feedback_index.get((message.arbitration_id, message.is_extended_id), ()):
                self._feedback[self.input_names.index(mapping.input)] = decode_feedback(mapping, message.data)

    # ------------------------------------------------------------------ commands
    def _frames(self, command: np.ndarray) -> tuple[list[Any], np.ndarray]:
        command = np.asarray(command, float)
        if command.shape != (len(self.motors),) or not np.all(np.isfinite(command)):
            raise ValueError(
                f"the CAN actuator needs {len(self.motors)} finite commands for {list(self.input_names)}; "
                f"received {command.tolist()}"
            )
        messages, applied = [], np.empty(len(self.motors))
        for k, motor in enumerate(self.motors):
            payload = encode_command(motor, command[k], self.counter)
            messages.append(self._message(motor.arbitration_id, payload, motor.extended_id))
            applied[k] = decode_payload(motor, payload)
        return messages, applied

    def frames_for(self, command: np.ndarray) -> list[str]:
        """The frames ``command`` would be sent as, in candump's ``ID#DATA`` notation (nothing is sent)."""
        messages, _ = self._frames(command)
        return [
            f"{m.arbitration_id:08X}#{bytes(m.data).hex().upper()}"
            if m.is_extended_id
            else f"{m.arbitration_id:03X}#{bytes(m.data).hex().upper()}"
            for m in messages
        ]

    def _send(self, command: np.ndarray) -> np.ndarray:
        messages, applied = self._frames(command)
        for message in messages:  # at once (a cyclic task's modify_data waits for its next tick)
            self.bus.send(message, self.send_timeout_s)
        if self.resend_period_s > 0:
            if len(self._tasks) == len(messages):
                for task, message in zip(self._tasks, messages, strict=True):
                    task.modify_data(message)  # the cyclic task repeats the newest frame
            else:
                self._tasks = [self.bus.send_periodic(m, self.resend_period_s) for m in messages]
        self.counter += 1
        self.last_applied = applied
        return applied

    def send(self, command: np.ndarray) -> np.ndarray:
        if self.fault is not None:
            raise OSError(f"CAN actuator fault: {self.fault}; nothing sent")
        with self._lock:
            if self._stopped:  # a command after the safe stop: never sent, never repeated
                raise OSError(
                    "the CAN actuator is in its safe stop; nothing sent until it is activated again"
                )
            return self._send(command)

    def feedback(self) -> np.ndarray | None:
        """The latest decoded feedback per input (NaN until a reply came); None without feedback frames."""
        return self._feedback.copy() if self._feedback_index else None

    def _stop_tasks(self) -> None:
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            try:
                task.stop()
            except Exception:  # noqa: BLE001 - the safe frames below are sent anyway
                pass

    def safe_stop(self, command: np.ndarray) -> None:
        if self.bus is None:
            return  # never opened: nothing was sent, nothing moves
        # never blocked by a send that hangs: take the lock if it comes quickly, else go ahead
        self._stopped = True  # before the lock: a send waiting for it finds the latch set
        locked = self._lock.acquire(timeout=self.send_timeout_s)
        try:
            self._stop_tasks()  # the cyclic task must not repeat the last command after the stop
            messages, applied = self._frames(command)
            for message in messages:
                self.bus.send(message, self.send_timeout_s)
            self.counter += 1
            self.last_applied = applied
            table = self.config.actuator
            if table["enable_id"] is not None and table["disable_payload"]:
                message = self._message(
                    table["enable_id"], bytes(table["disable_payload"]), table["enable_extended_id"]
                )
                self.bus.send(message, self.send_timeout_s)
        finally:
            if locked:
                self._lock.release()

    def deactivate(self) -> None:
        self._stop_tasks()
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self._owns_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None
