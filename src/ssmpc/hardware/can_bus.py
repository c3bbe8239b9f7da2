"""Motor commands over CAN with python-can (``pip install -e ".[hardware]"``).

Each model input maps to one CAN frame (``[[actuator.motors]]`` of the rig configuration): the
payload is ``prefix`` followed by ``offset + scale * command`` packed with ``format`` (e.g.
``"<h"``: a little-endian int16, rounded), sent on ``arbitration_id``. The command applied is the
packed value decoded back (what the motor controller receives). ``activate`` sends the optional
``enable_payload`` on ``enable_id``; ``safe_stop`` sends the safe command, then the optional
``disable_payload``. Tests run on python-can's ``virtual`` bus.
"""

from __future__ import annotations

import struct
import threading
from typing import Any

import numpy as np

from ssmpc.hardware.config import HardwareConfig, MotorMapping

__all__ = ["CANActuator", "encode_command", "decode_payload"]

_INTEGER = {"h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1), "i": (-(2**31), 2**31 - 1)}


def _can() -> Any:
    try:
        import can
    except ImportError as error:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            'the CAN actuator needs python-can: pip install -e ".[hardware]" (or pip install python-can)'
        ) from error
    return can


def encode_command(motor: MotorMapping, value: float) -> bytes:
    """The payload of one motor's frame for ``value`` (the model input's unit, e.g. N)."""
    raw = motor.offset + motor.scale * float(value)
    kind = motor.format[-1]
    if kind in _INTEGER:
        low, high = _INTEGER[kind]
        raw = int(min(max(round(raw), low), high))
    return bytes(motor.prefix) + struct.pack(motor.format, raw)


def decode_payload(motor: MotorMapping, payload: bytes) -> float:
    """The command a payload carries (inverse of :func:`encode_command` up to its rounding)."""
    (raw,) = struct.unpack(motor.format, bytes(payload[len(motor.prefix) :]))
    return (float(raw) - motor.offset) / motor.scale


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
        self._lock = threading.Lock()
        self._owns_bus = bus is None
        self.last_applied: np.ndarray | None = None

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
        if table["enable_id"] is not None:
            self.bus.send(
                self._message(table["enable_id"], bytes(table["enable_payload"])), self.send_timeout_s
            )

    def _send(self, command: np.ndarray) -> np.ndarray:
        command = np.asarray(command, float)
        if command.shape != (len(self.motors),) or not np.all(np.isfinite(command)):
            raise ValueError(
                f"the CAN actuator needs {len(self.motors)} finite commands for {list(self.input_names)}; "
                f"received {command.tolist()}"
            )
        applied = np.empty(len(self.motors))
        for k, motor in enumerate(self.motors):
            payload = encode_command(motor, command[k])
            self.bus.send(
                self._message(motor.arbitration_id, payload, motor.extended_id), self.send_timeout_s
            )
            applied[k] = decode_payload(motor, payload)
        self.last_applied = applied
        return applied

    def send(self, command: np.ndarray) -> np.ndarray:
        with self._lock:
            return self._send(command)

    def feedback(self) -> np.ndarray | None:
        return None

    def safe_stop(self, command: np.ndarray) -> None:
        if self.bus is None:
            return  # never opened: nothing was sent, nothing moves
        # never blocked by a send that hangs: take the lock if it comes quickly, else go ahead
        locked = self._lock.acquire(timeout=self.send_timeout_s)
        try:
            self._send(command)
            table = self.config.actuator
            if table["enable_id"] is not None and table["disable_payload"]:
                self.bus.send(
                    self._message(table["enable_id"], bytes(table["disable_payload"])), self.send_timeout_s
                )
        finally:
            if locked:
                self._lock.release()

    def deactivate(self) -> None:
        if self._owns_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None
