"""The rig's configuration file (TOML), validated before anything opens or moves.

Tables: ``[rig]`` (rate, latency), ``[tracker]`` (NDI Aurora), ``[actuator]`` (CAN bus and one
``[[actuator.motors]]`` per model input), ``[safety]`` (bounds, rate limit, spike guard, watchdog,
safe command), ``[runtime]`` (the overrun / missing-frame policy) and ``[sil]`` (the
software-in-the-loop testbed). Unknown tables or keys, wrong types, a missing ``tracker.port``
and a mapping that does not match the model's inputs are errors naming the field, e.g.
``ValueError: hw.toml: `actuator.motors[2].arbitration_id` must be int; received '0x143' (str)``.
See ``examples/hardware_rig.toml`` and the README's "On your own manipulator".
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import tomllib
from pathlib import Path
from typing import Any

__all__ = [
    "FeedbackMapping",
    "HardwareConfig",
    "MotorMapping",
    "load_hardware_config",
    "parse_hardware_config",
    "PAYLOAD_FORMATS",
]

#: struct formats a motor command may be packed as (value = offset + scale * command).
PAYLOAD_FORMATS = ("<h", ">h", "<H", ">H", "<i", ">i", "<f", ">f")
#: measurement channels the NDI adapter can make from a tool pose
TRACKER_CHANNELS = ("tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z")

_SCHEMA: dict[str, dict[str, tuple[type | tuple[type, ...], Any]]] = {
    "rig": {
        "sample_rate_hz": ((int, float), 40.0),
        "latency_s": ((int, float), 0.0),
        "name": (str, "rig"),
        "input_axes": (list, None),
    },
    "tracker": {
        "kind": (str, "aurora"),
        "port": (str, None),
        "tool": (int, 0),
        "channels": (list, list(TRACKER_CHANNELS)),
        "max_error_mm": ((int, float), 1.0),
        "spacing_mm": ((int, float), 1.0),
        "axis": (str, "z"),
        "rest_pose": ((str, list), "first"),
        "rest_frames": (int, 20),
        "rest_still_mm": ((int, float), 0.5),
        "poll_hz": ((int, float), 200.0),
        "frame_number_step": (int, 1),
        "registration": (str, None),
        "tissue_tool": (int, None),
    },
    "actuator": {
        "kind": (str, "can"),
        "interface": (str, "socketcan"),
        "channel": (str, "can0"),
        "bitrate": (int, 1_000_000),
        "motors": (list, None),
        "enable_id": (int, None),
        "enable_extended_id": (bool, False),
        "enable_payload": (list, []),
        "disable_payload": (list, []),
        "resend_period_s": ((int, float), 0.0),
        "release_s": ((int, float), 0.1),
        "feedback": (list, []),
    },
    "safety": {
        "lower": ((int, float, list), None),
        "upper": ((int, float, list), None),
        "safe_command": ((int, float, list), None),
        "max_rate_n_s": ((int, float), math.inf),
        "spike_n": ((int, float), math.inf),
        "watchdog_s": ((int, float), None),
        "send_timeout_s": ((int, float), None),
        "laser_after_steps": (int, 10),
        "stop_ramp": (bool, False),
    },
    "runtime": {
        "frame_timeout": ((int, float), 0.5),
        "max_gap_s": ((int, float), 1.0),
        "first_frame_s": ((int, float), 5.0),
        "max_predict_s": ((int, float), 0.5),
        "max_overruns": (int, 8),
        "realtime_priority": (int, 0),
    },
    "sil": {
        "design": (str, "diamond_70A"),
        "seed": (int, 0),
        "sensor_noise_mm": ((int, float), None),
        "command_phase": ((int, float), 0.5),
        "realtime_priority": (int, 0),
        "command_timeout_s": ((int, float), 0.25),
    },
}
_MOTOR: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "input": (str, None),
    "arbitration_id": (int, None),
    "scale": ((int, float), 1.0),
    "offset": ((int, float), 0.0),
    "format": (str, "<h"),
    "prefix": (list, []),
    "extended_id": (bool, False),
    "template": (list, None),
    "value_offset": (int, None),
    "dlc": (int, None),
    "counter_offset": (int, None),
    "counter_modulo": (int, 256),
}
_FEEDBACK: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "input": (str, None),
    "arbitration_id": (int, None),
    "extended_id": (bool, False),
    "value_offset": (int, 0),
    "format": (str, "<h"),
    "scale": ((int, float), 1.0),
    "offset": ((int, float), 0.0),
}


@dataclasses.dataclass(frozen=True)
class MotorMapping:
    """One model input -> one CAN frame, a payload template (see :mod:`ssmpc.hardware.can_bus`):
    ``dlc`` bytes starting from ``template`` (zero-padded), the value ``offset + scale * command``
    packed with ``format`` at ``value_offset``, and an optional rolling counter byte at
    ``counter_offset`` (advanced by every command the loop sends, modulo ``counter_modulo``).
    ``prefix`` (older files) is a template that ends where the value starts."""

    input: str
    arbitration_id: int
    scale: float = 1.0
    offset: float = 0.0
    format: str = "<h"
    prefix: tuple[int, ...] = ()
    extended_id: bool = False
    template: tuple[int, ...] = ()
    value_offset: int = 0
    dlc: int = 2
    counter_offset: int | None = None
    counter_modulo: int = 256


@dataclasses.dataclass(frozen=True)
class FeedbackMapping:
    """A drive's reply frame -> one model input's feedback (e.g. a load cell):
    ``(unpack(format, data[value_offset:]) - offset) / scale``."""

    input: str
    arbitration_id: int
    extended_id: bool = False
    value_offset: int = 0
    format: str = "<h"
    scale: float = 1.0
    offset: float = 0.0


@dataclasses.dataclass(frozen=True)
class HardwareConfig:
    """A validated rig configuration (the tables of the file; see the module notes)."""

    rig: dict[str, Any]
    tracker: dict[str, Any]
    actuator: dict[str, Any]
    safety: dict[str, Any]
    runtime: dict[str, Any]
    sil: dict[str, Any]
    motors: tuple[MotorMapping, ...]
    source: str = "<config>"
    feedback: tuple[FeedbackMapping, ...] = ()

    @property
    def sample_period(self) -> float:
        return 1.0 / float(self.rig["sample_rate_hz"])

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(m.input for m in self.motors)

    def check_model(self, model: Any) -> None:
        """The motors must map the model's inputs (same names, same order) and the tracker its channels."""
        inputs = tuple(model.input_names_)
        if self.motors and self.input_names != inputs:
            raise ValueError(
                f"{self.source}: `actuator.motors[].input` must list the model's inputs {list(inputs)} "
                f"in order; received {list(self.input_names)}"
            )
        channels = tuple(self.tracker["channels"])
        if self.tracker["kind"] != "sil" and channels != tuple(model.measurement_names_):
            raise ValueError(
                f"{self.source}: `tracker.channels` must be the model's channels "
                f"{list(model.measurement_names_)}; received {list(channels)}"
            )

    def to_dict(self) -> dict[str, Any]:
        out = {k: dict(getattr(self, k)) for k in ("rig", "tracker", "actuator", "safety", "runtime", "sil")}
        out["actuator"]["motors"] = [dataclasses.asdict(m) for m in self.motors]
        out["actuator"]["feedback"] = [dataclasses.asdict(m) for m in self.feedback]
        return out


def _check(where: str, key: str, value: Any, kinds: type | tuple[type, ...]) -> Any:
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    if isinstance(value, bool) and bool not in kinds:
        ok = False
    else:
        ok = isinstance(value, kinds)
    if not ok:
        names = " or ".join(k.__name__ for k in kinds)
        raise TypeError(f"{where}: `{key}` must be {names}; received {value!r} ({type(value).__name__})")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: `{key}` must be finite; received {value!r}")
    return value


def _table(source: str, name: str, values: Any, schema: dict[str, tuple[Any, Any]]) -> dict[str, Any]:
    if not isinstance(values, dict):
        raise TypeError(f"{source}: `{name}` must be a table; received {values!r}")
    unknown = sorted(set(values) - set(schema))
    if unknown:
        raise ValueError(
            f"{source}: unknown key(s) {unknown} in `[{name}]`; expected some of {sorted(schema)}"
        )
    out = {}
    for key, (kinds, default) in schema.items():
        if key in values:
            out[key] = _check(source, f"{name}.{key}", values[key], kinds)
        else:
            out[key] = default
    return out


def _numbers(source: str, field: str, value: Any, n: int) -> list[float] | None:
    if value is None:
        return None
    values = value if isinstance(value, list) else [value] * n
    if len(values) != n or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values
    ):
        raise ValueError(
            f"{source}: `{field}` must be a number or {n} numbers (one per input); received {value!r}"
        )
    return [float(v) for v in values]


def parse_hardware_config(values: dict[str, Any], source: str = "<config>") -> HardwareConfig:
    """Validate the tables of a rig configuration (see the module notes)."""
    unknown = sorted(set(values) - set(_SCHEMA))
    if unknown:
        raise ValueError(f"{source}: unknown table(s) {unknown}; expected some of {sorted(_SCHEMA)}")
    tables = {name: _table(source, name, values.get(name, {}), schema) for name, schema in _SCHEMA.items()}
    rig, tracker, actuator, safety = tables["rig"], tables["tracker"], tables["actuator"], tables["safety"]
    _refuse_unused(source, values, tracker["kind"], actuator["kind"])
    if not rig["sample_rate_hz"] > 0:
        raise ValueError(
            f"{source}: `rig.sample_rate_hz` must be positive; received {rig['sample_rate_hz']!r}"
        )
    if not 0 <= rig["latency_s"] < 1:
        raise ValueError(
            f"{source}: `rig.latency_s` must be seconds in [0, 1); received {rig['latency_s']!r}"
        )
    axes = rig["input_axes"]
    allowed_axes = ("y+", "y-", "z+", "z-", "y", "z")
    if axes is not None and (not axes or any(a not in allowed_axes for a in axes)):
        raise ValueError(
            f"{source}: `rig.input_axes` must give one of {list(allowed_axes)} per input; received {axes!r}"
        )
    kinds = ("aurora", "dummy", "sil")
    if tracker["kind"] not in kinds:
        raise ValueError(
            f"{source}: `tracker.kind` must be one of {list(kinds)}; received {tracker['kind']!r}"
        )
    if tracker["kind"] == "aurora" and not tracker["port"]:
        raise ValueError(f"{source}: `tracker.port` (the serial port, e.g. '/dev/ttyUSB0') is missing")
    bad = [c for c in tracker["channels"] if c not in TRACKER_CHANNELS]
    if bad or not tracker["channels"]:
        raise ValueError(
            f"{source}: `tracker.channels` must be some of {list(TRACKER_CHANNELS)}; "
            f"received {tracker['channels']!r}"
        )
    rest = tracker["rest_pose"]
    if not (
        rest in ("first", "none")
        or (
            isinstance(rest, list)
            and len(rest) == 3
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in rest)
        )
    ):
        raise ValueError(
            f"{source}: `tracker.rest_pose` must be 'first', 'none' or 3 numbers (mm); received {rest!r}"
        )
    if tracker["axis"] not in ("x", "y", "z"):
        raise ValueError(f"{source}: `tracker.axis` must be 'x', 'y' or 'z'; received {tracker['axis']!r}")
    if tracker["tissue_tool"] is not None and not (0 <= tracker["tissue_tool"] != tracker["tool"]):
        raise ValueError(
            f"{source}: `tracker.tissue_tool` must be the index of another tool than `tracker.tool` "
            f"({tracker['tool']}); received {tracker['tissue_tool']!r}"
        )
    if tracker["registration"] is not None:
        from ssmpc.hardware.registration import load_registration

        try:
            load_registration(tracker["registration"])
        except (ValueError, FileNotFoundError) as error:
            raise ValueError(f"{source}: `tracker.registration`: {error}") from error
    if tracker["frame_number_step"] < 1:
        raise ValueError(
            f"{source}: `tracker.frame_number_step` must be an integer >= 1 (how much the tracker's frame "
            f"number advances per sample); received {tracker['frame_number_step']!r}"
        )
    for key in ("max_error_mm", "spacing_mm", "poll_hz", "rest_still_mm"):
        if not tracker[key] > 0:
            raise ValueError(f"{source}: `tracker.{key}` must be positive; received {tracker[key]!r}")
    if tracker["tool"] < 0:
        raise ValueError(
            f"{source}: `tracker.tool` must be the index of a tool (an integer >= 0); "
            f"received {tracker['tool']!r}"
        )
    if tracker["rest_frames"] < 1:
        raise ValueError(f"{source}: `tracker.rest_frames` must be >= 1; received {tracker['rest_frames']!r}")
    motors = _motors(source, actuator)
    n = len(motors) if motors else None
    for key in ("lower", "upper", "safe_command"):
        if safety[key] is not None:
            if n is None:
                raise ValueError(f"{source}: `safety.{key}` needs `[[actuator.motors]]` to know the inputs")
            safety[key] = _numbers(source, f"safety.{key}", safety[key], n)
    if motors and (safety["lower"] is None or safety["upper"] is None):
        missing = [k for k in ("lower", "upper") if safety[k] is None]
        raise ValueError(f"{source}: `safety.{missing[0]}` (the command bound of every input) is missing")
    for key in ("max_rate_n_s", "spike_n", "watchdog_s", "send_timeout_s"):
        if safety[key] is not None and not safety[key] > 0:
            raise ValueError(f"{source}: `safety.{key}` must be positive; received {safety[key]!r}")
    period = 1.0 / float(rig["sample_rate_hz"])
    # a missing frame leaves (1 + frame_timeout) periods between two commands, plus the compute time
    gap = (1.5 + float(tables["runtime"]["frame_timeout"])) * period
    if safety["watchdog_s"] is not None and safety["watchdog_s"] <= gap:
        raise ValueError(
            f"{source}: `safety.watchdog_s` must be longer than (1.5 + `runtime.frame_timeout`) sample "
            f"periods ({gap:g} s at `rig.sample_rate_hz` = {rig['sample_rate_hz']:g}): a missing frame "
            f"already leaves that long between two commands; received {safety['watchdog_s']!r}"
        )
    if safety["send_timeout_s"] is not None and safety["send_timeout_s"] > period:
        raise ValueError(
            f"{source}: `safety.send_timeout_s` must be at most one sample period ({period:g} s): a send "
            f"that takes longer has missed its slot; received {safety['send_timeout_s']!r}"
        )
    rate_step = safety["max_rate_n_s"] * period
    if math.isfinite(safety["spike_n"]) and math.isfinite(rate_step) and safety["spike_n"] <= rate_step:
        raise ValueError(
            f"{source}: `safety.spike_n` ({safety['spike_n']:g}) must be above the rate limit's step "
            f"`max_rate_n_s` * period = {rate_step:g}, or the rate limiter can never engage (every "
            "jump it would limit is held as a spike); raise `spike_n` or lower `max_rate_n_s`"
        )
    if safety["laser_after_steps"] < 1:
        raise ValueError(
            f"{source}: `safety.laser_after_steps` must be an integer >= 1 (tracked steps before the "
            f"laser may go on); received {safety['laser_after_steps']!r}"
        )
    timeout = tables["sil"]["command_timeout_s"]
    if not timeout > gap:
        raise ValueError(
            f"{source}: `sil.command_timeout_s` must be longer than (1.5 + `runtime.frame_timeout`) "
            f"sample periods ({gap:g} s): a missing frame already leaves that long between two commands; "
            f"received {timeout!r}"
        )
    for key, value in tables["runtime"].items():
        if not (value > 0 or (key in ("max_overruns", "realtime_priority") and value == 0)):
            raise ValueError(f"{source}: `runtime.{key}` must be positive; received {value!r}")
    phase = tables["sil"]["command_phase"]
    if not 0 < phase < 1:
        raise ValueError(f"{source}: `sil.command_phase` must be in (0, 1); received {phase!r}")
    if not 0 <= actuator["release_s"] < 5:
        raise ValueError(
            f"{source}: `actuator.release_s` must be seconds in [0, 5) (how long the drives take to let go "
            f"of a decay's hold, used without feedback); received {actuator['release_s']!r}"
        )
    feedback = _feedback(source, actuator, motors)
    _check_payload_ranges(source, motors, safety)
    if not (actuator["resend_period_s"] == 0 or 0 < actuator["resend_period_s"] < period):
        raise ValueError(
            f"{source}: `actuator.resend_period_s` must be 0 (off) or below one sample period "
            f"({period:g} s); received {actuator['resend_period_s']!r}"
        )
    return HardwareConfig(**tables, motors=motors, source=source, feedback=feedback)


#: the keys a SIL tracker / actuator uses (the others configure hardware adapters)
_SIL_KEYS = {"tracker": {"kind", "channels"}, "actuator": {"kind", "release_s"}}


def _refuse_unused(source: str, values: dict[str, Any], tracker_kind: str, actuator_kind: str) -> None:
    """A key the configured kinds would not use is an error, never silently ignored."""
    for table, kind in (("tracker", tracker_kind), ("actuator", actuator_kind)):
        given = set(values.get(table, {}) or {})
        if kind == "sil" and given - _SIL_KEYS[table]:
            unused = sorted(given - _SIL_KEYS[table])
            raise ValueError(
                f"{source}: `{table}.{unused[0]}` is not used by a SIL {table} (`{table}.kind` = 'sil'); "
                f"remove {['`' + table + '.' + k + '`' for k in unused]}"
            )
    if values.get("sil") and "sil" not in (tracker_kind, actuator_kind):
        raise ValueError(
            f"{source}: the `[sil]` table is used only with `tracker.kind` / `actuator.kind` = 'sil'; "
            f"received kinds {tracker_kind!r} / {actuator_kind!r}"
        )


def _motors(source: str, actuator: dict[str, Any]) -> tuple[MotorMapping, ...]:
    if actuator["kind"] not in ("can", "sil"):
        raise ValueError(f"{source}: `actuator.kind` must be 'can' or 'sil'; received {actuator['kind']!r}")
    for key in ("enable_payload", "disable_payload"):
        _bytes(source, f"actuator.{key}", actuator[key])
    top = 0x1FFFFFFF if actuator["enable_extended_id"] else 0x7FF
    if actuator["enable_id"] is not None and not 0 <= actuator["enable_id"] <= top:
        kind = "an extended (29-bit)" if actuator["enable_extended_id"] else "a standard (11-bit)"
        raise ValueError(
            f"{source}: `actuator.enable_id` must be {kind} CAN id in [0, {top:#x}] "
            f"(`enable_extended_id` = {str(actuator['enable_extended_id']).lower()}); "
            f"received {actuator['enable_id']!r}"
        )
    raw = actuator["motors"]
    if raw is None:
        if actuator["kind"] == "can":
            raise ValueError(f"{source}: `[[actuator.motors]]` is missing: map every model input to a CAN id")
        return ()
    motors = []
    for index, entry in enumerate(raw):
        where = f"actuator.motors[{index}]"
        table = _table(source, where, entry, _MOTOR)
        for key in ("input", "arbitration_id"):
            if table[key] is None:
                raise ValueError(f"{source}: `{where}.{key}` is missing")
        _check_can_id(source, where, table)
        if table["format"] not in PAYLOAD_FORMATS:
            raise ValueError(
                f"{source}: `{where}.format` must be one of {list(PAYLOAD_FORMATS)}; "
                f"received {table['format']!r}"
            )
        prefix = _bytes(source, f"{where}.prefix", table["prefix"])
        size = struct.calcsize(table["format"])
        if table["template"] is not None and prefix:
            raise ValueError(f"{source}: `{where}`: give `template` or `prefix`, not both")
        template = _bytes(source, f"{where}.template", table["template"]) if table["template"] else prefix
        value_offset = table["value_offset"] if table["value_offset"] is not None else len(prefix)
        counter_end = table["counter_offset"] + 1 if table["counter_offset"] is not None else 0
        default_dlc = max(len(template), value_offset + size, counter_end)
        dlc = table["dlc"] if table["dlc"] is not None else default_dlc
        if not 0 <= dlc <= 8:
            raise ValueError(f"{source}: `{where}.dlc` must be 0-8 bytes (classic CAN); received {dlc!r}")
        if value_offset < 0 or value_offset + size > dlc:
            raise ValueError(
                f"{source}: `{where}`: the value ({size} bytes at `value_offset` {value_offset}) must fit "
                f"the frame's {dlc} bytes (`dlc`)"
            )
        if len(template) > dlc:
            raise ValueError(
                f"{source}: `{where}.template` ({len(template)} bytes) must fit the frame's {dlc} "
                "bytes (`dlc`)"
            )
        counter = table["counter_offset"]
        if counter is not None:
            inside_value = value_offset <= counter < value_offset + size
            if not 0 <= counter < dlc or inside_value or counter < len(template):
                raise ValueError(
                    f"{source}: `{where}.counter_offset` must be a byte of the frame (0-{dlc - 1}) outside "
                    f"the value's bytes {value_offset}-{value_offset + size - 1} and the template's fixed "
                    f"bytes (0-{len(template) - 1}); received {counter!r}"
                )
            if not 2 <= table["counter_modulo"] <= 256:
                raise ValueError(
                    f"{source}: `{where}.counter_modulo` must be 2-256; received {table['counter_modulo']!r}"
                )
        if table["scale"] == 0:
            raise ValueError(f"{source}: `{where}.scale` must not be 0")
        motors.append(
            MotorMapping(
                **(
                    table
                    | {
                        "prefix": prefix,
                        "template": template,
                        "value_offset": value_offset,
                        "dlc": dlc,
                        "scale": float(table["scale"]),
                        "offset": float(table["offset"]),
                    }
                )
            )
        )
    names = [m.input for m in motors]
    if len(set(names)) != len(names):
        raise ValueError(f"{source}: `actuator.motors[].input` must be unique; received {names}")
    ids = [(m.arbitration_id, m.extended_id) for m in motors]
    if actuator["enable_id"] is not None:
        ids.append((actuator["enable_id"], actuator["enable_extended_id"]))
    if len(set(ids)) != len(ids):
        raise ValueError(
            f"{source}: `actuator.motors[].arbitration_id` (and `enable_id`) must be distinct; received "
            f"{[hex(i) for i, _ in ids]}"
        )
    return tuple(motors)


def _check_can_id(source: str, where: str, table: dict[str, Any]) -> None:
    """``arbitration_id`` within an 11-bit (standard) or 29-bit (``extended_id``) CAN id."""
    top = 0x1FFFFFFF if table["extended_id"] else 0x7FF
    if not 0 <= table["arbitration_id"] <= top:
        raise ValueError(
            f"{source}: `{where}.arbitration_id` must be an integer in [0, {top:#x}]; "
            f"received {table['arbitration_id']!r}"
        )


def _feedback(
    source: str, actuator: dict[str, Any], motors: tuple[MotorMapping, ...]
) -> tuple[FeedbackMapping, ...]:
    out = []
    inputs = [m.input for m in motors]
    for index, entry in enumerate(actuator["feedback"]):
        where = f"actuator.feedback[{index}]"
        table = _table(source, where, entry, _FEEDBACK)
        for key in ("input", "arbitration_id"):
            if table[key] is None:
                raise ValueError(f"{source}: `{where}.{key}` is missing")
        if table["input"] not in inputs:
            raise ValueError(
                f"{source}: `{where}.input` must be one of the motors' inputs {inputs}; "
                f"received {table['input']!r}"
            )
        if table["format"] not in PAYLOAD_FORMATS:
            raise ValueError(
                f"{source}: `{where}.format` must be one of {list(PAYLOAD_FORMATS)}; "
                f"received {table['format']!r}"
            )
        if table["value_offset"] < 0 or table["value_offset"] + struct.calcsize(table["format"]) > 8:
            raise ValueError(
                f"{source}: `{where}.value_offset`: the value must fit 8 bytes; "
                f"received {table['value_offset']!r}"
            )
        if table["scale"] == 0:
            raise ValueError(f"{source}: `{where}.scale` must not be 0")
        _check_can_id(source, where, table)
        key = (table["arbitration_id"], table["extended_id"])
        if any((m.arbitration_id, m.extended_id) == key for m in motors):
            raise ValueError(
                f"{source}: `{where}.arbitration_id` {table['arbitration_id']:#x} is a command frame's id; "
                "a reply must come on its own id"
            )
        out.append(
            FeedbackMapping(**(table | {"scale": float(table["scale"]), "offset": float(table["offset"])}))
        )
    names = [f.input for f in out]
    if len(set(names)) != len(names):
        raise ValueError(f"{source}: `actuator.feedback[].input` must be unique; received {names}")
    for a in out:  # one reply frame may carry several values, in bytes that do not overlap
        for b in out:
            if a is not b and (a.arbitration_id, a.extended_id) == (b.arbitration_id, b.extended_id):
                if a.value_offset <= b.value_offset < a.value_offset + struct.calcsize(a.format):
                    raise ValueError(
                        f"{source}: `actuator.feedback[]` {a.input!r} and {b.input!r} read overlapping "
                        f"bytes of frame {a.arbitration_id:#x}"
                    )
    return tuple(out)


#: the raw range of each integer payload format
_INTEGER_RANGES = {"h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1), "i": (-(2**31), 2**31 - 1)}


def _check_payload_ranges(source: str, motors: tuple[MotorMapping, ...], safety: dict[str, Any]) -> None:
    """Every command the safety layer lets through must fit its motor's payload (no silent saturation)."""
    if not motors or safety["lower"] is None or safety["upper"] is None:
        return
    for k, motor in enumerate(motors):
        kind = motor.format[-1]
        if kind not in _INTEGER_RANGES:
            continue
        low, high = _INTEGER_RANGES[kind]
        raws = [motor.offset + motor.scale * v for v in (safety["lower"][k], safety["upper"][k])]
        if min(raws) < low or max(raws) > high:
            raise ValueError(
                f"{source}: `actuator.motors[{k}]`: commands in [`safety.lower`, `safety.upper`] = "
                f"[{safety['lower'][k]:g}, {safety['upper'][k]:g}] map to raw values "
                f"[{min(raws):g}, {max(raws):g}] that `format` {motor.format!r} cannot hold "
                f"([{low}, {high}]); "
                "change `scale`, `offset` or the bounds"
            )


def _bytes(source: str, field: str, values: Any) -> tuple[int, ...]:
    if (
        not isinstance(values, list)
        or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in values)
        or len(values) > 8
    ):
        raise ValueError(f"{source}: `{field}` must be up to 8 bytes (integers 0-255); received {values!r}")
    return tuple(values)


def load_hardware_config(path: str | os.PathLike[str]) -> HardwareConfig:
    """Read and validate a rig configuration file (TOML)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`--config`: no rig configuration file at {path}")
    try:
        values = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML ({error})") from error
    tracker = values.get("tracker")
    if isinstance(tracker, dict) and isinstance(tracker.get("registration"), str):
        # a registration file is found beside the configuration, wherever the command runs
        tracker["registration"] = str(path.parent / tracker["registration"])
    return parse_hardware_config(values, source=str(path))
