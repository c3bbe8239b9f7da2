"""Rig configuration, the NDI and CAN adapters without hardware, and the SIL server (issue 15)."""

from __future__ import annotations

import copy
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ssmpc.hardware.config import load_hardware_config, parse_hardware_config

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hardware_rig.toml"


@pytest.fixture(scope="module")
def example() -> dict:
    return tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))


class RealModel:
    """The channels and inputs of a model fitted on the bundled real data."""

    measurement_names_ = ("tip_x", "tip_y", "tip_z")
    input_names_ = ("y_motor_cmd", "z_motor_cmd")


def test_the_example_configuration_is_valid_and_matches_a_real_data_model(example) -> None:
    config = load_hardware_config(EXAMPLE)
    config.check_model(RealModel())
    assert config.input_names == ("y_motor_cmd", "z_motor_cmd") and config.sample_period == 0.025
    assert config.motors[0].arbitration_id == 0x141 and config.safety["lower"] == [-3.0, -3.0]


@pytest.mark.parametrize(
    "edit, error, match",
    [
        (
            lambda c: c["tracker"].update(prot="/dev/ttyUSB0"),
            ValueError,
            r"unknown key\(s\) \['prot'\] in `\[tracker\]`",
        ),
        (lambda c: c.update(extra={}), ValueError, r"unknown table\(s\) \['extra'\]"),
        (
            lambda c: c["rig"].update(sample_rate_hz="40"),
            TypeError,
            r"`rig.sample_rate_hz` must be int or float; received '40'",
        ),
        (lambda c: c["tracker"].pop("port"), ValueError, r"`tracker.port` .* is missing"),
        (
            lambda c: c["actuator"]["motors"][1].update(arbitration_id=0x900),
            ValueError,
            r"`actuator.motors\[1\].arbitration_id` must be an integer in \[0, 0x7ff\]",
        ),
        (
            lambda c: c["actuator"]["motors"][0].update(format="<q"),
            ValueError,
            r"`actuator.motors\[0\].format` must be one of",
        ),
        (
            lambda c: c["actuator"]["motors"][0].update(input="z_motor_cmd"),
            ValueError,
            r"`actuator.motors\[\].input` must be unique",
        ),
        (
            lambda c: c["safety"].update(lower=[0.0]),
            ValueError,
            r"`safety.lower` must be a number or 2 numbers",
        ),
        (lambda c: c["safety"].pop("upper"), ValueError, r"`safety.upper` .* is missing"),
        (
            lambda c: c["actuator"]["motors"][0].update(prefix=[300]),
            ValueError,
            r"`actuator.motors\[0\].prefix` must be up to 8 bytes",
        ),
        (lambda c: c["tracker"].update(rest_pose="last"), ValueError, r"`tracker.rest_pose` must be 'first'"),
    ],
)
def test_bad_configurations_name_the_field(example, edit, error, match) -> None:
    values = copy.deepcopy(example)
    edit(values)
    with pytest.raises(error, match=match):
        parse_hardware_config(values, "hw.toml")


def test_a_mapping_that_does_not_match_the_model_is_refused(example) -> None:
    values = copy.deepcopy(example)
    values["actuator"]["motors"] = values["actuator"]["motors"][::-1]
    config = parse_hardware_config(values, "hw.toml")
    with pytest.raises(ValueError, match=r"`actuator.motors\[\].input` must list the model's inputs"):
        config.check_model(RealModel())
    values = copy.deepcopy(example)
    values["tracker"]["channels"] = ["tip_x", "tip_y"]
    with pytest.raises(ValueError, match=r"`tracker.channels` must be the model's channels"):
        parse_hardware_config(values, "hw.toml").check_model(RealModel())


def test_the_track_command_refuses_a_bad_config_before_anything_moves(
    tmp_path: Path, example, capsys
) -> None:
    from ssmpc.cli.main import main

    text = EXAMPLE.read_text(encoding="utf-8").replace('port = "/dev/ttyUSB0"', "")
    (tmp_path / "hw.toml").write_text(text, encoding="utf-8")
    code = main(
        [
            "track",
            "--model",
            str(tmp_path / "missing.npz"),
            "--reference",
            "circle_2s",
            "--plant",
            "ssmpc.hardware.rigs:HardwareRig",
            "--config",
            str(tmp_path / "hw.toml"),
        ]
    )
    assert code != 0
    code = main(
        [
            "collect",
            "--out",
            str(tmp_path / "out"),
            "--plant",
            "ssmpc.hardware.rigs:HardwareRig",
            "--config",
            str(tmp_path / "hw.toml"),
        ]
    )
    assert code != 0 and "`tracker.port`" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    code = main(["collect", "--out", str(tmp_path / "out"), "--plant", "ssmpc.hardware.nowhere:Rig"])
    assert code != 0 and "cannot import module" in capsys.readouterr().err
    code = main(
        [
            "collect",
            "--out",
            str(tmp_path / "out"),
            "--plant",
            "ssmpc.hardware.sil:SILRig",
            "--runtime",
            "simulated",
        ]
    )
    assert code != 0 and "wall-clock time only" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- CAN
def test_can_actuator_sends_the_mapped_ids_and_payloads_on_a_virtual_bus(example) -> None:
    can = pytest.importorskip("can", reason="python-can is in the [hardware] extra")
    from ssmpc.hardware.can_bus import CANActuator

    values = copy.deepcopy(example)
    values["actuator"] |= {"interface": "virtual", "channel": "ssmpc-test", "resend_period_s": 0.0}
    config = parse_hardware_config(values, "hw.toml")
    listener = can.Bus(interface="virtual", channel="ssmpc-test")
    actuator = CANActuator(config)
    try:
        actuator.configure()
        actuator.activate()
        applied = actuator.send(np.array([1.234, -2.0]))
        actuator.safe_stop(np.array([0.0, 0.0]))
        received = [listener.recv(1.0) for _ in range(6)]
    finally:
        actuator.deactivate()
        listener.shutdown()
    ids = [m.arbitration_id for m in received]
    payloads = [bytes(m.data) for m in received]
    assert ids == [0x100, 0x141, 0x142, 0x141, 0x142, 0x100]
    assert payloads[0] == b"\x01" and payloads[-1] == b"\x00"  # enable, then disable after the safe command
    value = (123).to_bytes(2, "little", signed=True)  # 1.234 * 100 -> 123, at bytes 4-5, counter 0 at byte 7
    assert payloads[1] == bytes([0xA1, 0, 0, 0]) + value + bytes([0, 0])
    assert payloads[2] == bytes([0xA1, 0, 0, 0]) + (-200).to_bytes(2, "little", signed=True) + bytes([0, 0])
    assert payloads[3] == payloads[4] == bytes([0xA1, 0, 0, 0, 0, 0, 0, 1])  # the safe command, counter 1
    assert np.allclose(applied, [1.23, -2.0])  # the command the drives receive, after rounding
    assert not any(m.is_extended_id for m in received)


def _virtual(example: dict, channel: str, **actuator) -> Any:
    values = copy.deepcopy(example)
    values["actuator"] |= {"interface": "virtual", "channel": channel} | actuator
    return values


def test_can_frames_follow_the_payload_template_with_extended_ids_and_a_rolling_counter(example) -> None:
    can = pytest.importorskip("can", reason="python-can is in the [hardware] extra")
    from ssmpc.hardware.can_bus import CANActuator

    values = _virtual(
        example, "ssmpc-template", enable_id=0x18FF0001, enable_extended_id=True, resend_period_s=0.0
    )
    for motor, motor_id in zip(values["actuator"]["motors"], (0x141, 0x142), strict=True):
        motor.pop("prefix", None)
        motor |= {
            "template": [0xA1, 0x5A],  # the drive's command code and a fixed byte
            "value_offset": 4,
            "dlc": 8,
            "counter_offset": 7,
        }
        motor["arbitration_id"] = motor_id
    config = parse_hardware_config(values, "hw.toml")
    listener = can.Bus(interface="virtual", channel="ssmpc-template")
    actuator = CANActuator(config)
    try:
        actuator.configure()
        actuator.activate()
        actuator.send(np.array([1.5, -2.0]))
        actuator.send(np.array([1.5, -2.0]))
        received = [listener.recv(1.0) for _ in range(5)]
    finally:
        actuator.deactivate()
        listener.shutdown()
    enable, first, _, again, _ = received
    assert enable.is_extended_id and enable.arbitration_id == 0x18FF0001  # a 29-bit id stays 29-bit
    value = (150).to_bytes(2, "little")  # 1.5 * 100 at bytes 4-5 of an 8-byte frame, counter 0 at byte 7
    assert first.dlc == 8 and bytes(first.data) == bytes([0xA1, 0x5A, 0, 0]) + value + bytes([0, 0])
    assert again.data[7] == 1 and again.data[:7] == first.data[:7]  # the counter advances per command
    frames = actuator.frames_for(np.array([0.0, 0.0]))  # what `ssmpc rig check` shows; nothing is sent
    assert frames == ["141#A15A000000000002", "142#A15A000000000002"]  # value 0, counter 2


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda c: c["actuator"]["motors"][1].update(arbitration_id=0x141), r"must be distinct"),
        (lambda c: c["actuator"].update(enable_id=0x18FF0001), r"`actuator.enable_id` must be a standard"),
        (lambda c: c["actuator"]["motors"][0].update(scale=20000.0), r"cannot hold \(\[-32768, 32767\]\)"),
        (lambda c: c["actuator"]["motors"][0].update(dlc=3), r"must fit the frame's 3 bytes"),
        (
            lambda c: c["actuator"]["motors"][0].update(counter_offset=0),
            r"`actuator.motors\[0\].counter_offset`",
        ),
        (lambda c: c["actuator"].update(resend_period_s=0.05), r"`actuator.resend_period_s` must be 0"),
        (lambda c: c["safety"].update(spike_n=1.5), r"`safety.spike_n` \(1.5\) must be above"),
        (
            lambda c: c["safety"].update(watchdog_s=0.02),
            r"`safety.watchdog_s` must be longer than \(1.5 \+ `runtime.frame_timeout`\)",
        ),
        (lambda c: c["tracker"].update(tool=-1), r"`tracker.tool` must be the index of a tool"),
        (
            lambda c: c["actuator"].update(feedback=[{"input": "y_motor_cmd", "arbitration_id": 0x141}]),
            r"`actuator.feedback\[0\].arbitration_id` 0x141 is a command frame's id",
        ),
        (
            lambda c: c["actuator"].update(
                feedback=[
                    {"input": "y_motor_cmd", "arbitration_id": 0x241, "value_offset": 0},
                    {"input": "z_motor_cmd", "arbitration_id": 0x241, "value_offset": 1},
                ]
            ),
            r"read overlapping bytes of frame 0x241",
        ),
        (
            lambda c: c["actuator"].update(feedback=[{"input": "y_motor_cmd", "arbitration_id": 0x7FFFF}]),
            r"`actuator.feedback\[0\].arbitration_id` must be an integer in \[0, 0x7ff\]",
        ),
        (lambda c: c.update(sil={"design": "diamond_70A"}), r"the `\[sil\]` table is used only with"),
        (
            lambda c: c.update(tracker={"kind": "sil", "port": "/dev/ttyUSB0"}, actuator={"kind": "sil"}),
            r"`tracker.port` is not used by a SIL tracker",
        ),
        (lambda c: c["rig"].update(input_axes=["y", "w"]), r"`rig.input_axes` must give one of"),
        (
            lambda c: c["actuator"].update(feedback=[{"input": "x_motor", "arbitration_id": 0x241}]),
            r"`actuator.feedback\[0\].input` must be one of the motors' inputs",
        ),
    ],
)
def test_bad_can_and_safety_fields_are_refused_by_name(example, edit, match) -> None:
    """Every field is used or refused with a message naming it."""
    values = copy.deepcopy(example)
    edit(values)
    with pytest.raises(ValueError, match=match):
        parse_hardware_config(values, "hw.toml")


def test_a_default_frame_length_holds_the_counter_and_one_reply_may_carry_two_values(example) -> None:
    values = copy.deepcopy(example)
    for motor in values["actuator"]["motors"]:
        for key in ("template", "value_offset", "dlc", "counter_offset"):
            motor.pop(key, None)
        motor |= {"prefix": [0xA1, 0x00], "counter_offset": 5}  # no dlc: the counter's byte counts
    values["actuator"]["feedback"] = [
        {"input": "y_motor_cmd", "arbitration_id": 0x241, "value_offset": 0},
        {"input": "z_motor_cmd", "arbitration_id": 0x241, "value_offset": 2},
    ]
    config = parse_hardware_config(values, "hw.toml")
    assert config.motors[0].dlc == 6 and len(config.feedback) == 2


def test_the_can_actuator_sends_nothing_after_its_safe_stop(example) -> None:
    can = pytest.importorskip("can", reason="python-can is in the [hardware] extra")
    from ssmpc.hardware.can_bus import CANActuator

    config = parse_hardware_config(_virtual(example, "ssmpc-latch", resend_period_s=0.005), "hw.toml")
    listener = can.Bus(interface="virtual", channel="ssmpc-latch")
    actuator = CANActuator(config)
    try:
        actuator.configure()
        actuator.activate()
        actuator.send(np.array([1.0, 1.0]))
        actuator.safe_stop(np.array([0.0, 0.0]))
        with pytest.raises(OSError, match="in its safe stop"):
            actuator.send(np.array([2.0, 2.0]))  # e.g. a send that raced the stop
        time.sleep(0.05)
        frames = []
        while (message := listener.recv(0.02)) is not None:
            frames.append(message)
    finally:
        actuator.deactivate()
        listener.shutdown()
    commands = [m for m in frames if m.arbitration_id == 0x141]
    assert commands and all(m.data[4:6] != (200).to_bytes(2, "little") for m in commands)  # 2.0 never sent
    assert commands[-1].data[4:6] == bytes([0, 0])  # and the last one is the safe command, not repeated


def test_can_feedback_frames_are_decoded_and_an_error_frame_stops_the_sends(example) -> None:
    can = pytest.importorskip("can", reason="python-can is in the [hardware] extra")
    from ssmpc.hardware.can_bus import CANActuator

    feedback = [
        {"input": "y_motor_cmd", "arbitration_id": 0x241, "value_offset": 2, "scale": 100.0},
        {"input": "z_motor_cmd", "arbitration_id": 0x242, "value_offset": 2, "scale": 100.0},
    ]
    config = parse_hardware_config(_virtual(example, "ssmpc-feedback", feedback=feedback), "hw.toml")
    drive = can.Bus(interface="virtual", channel="ssmpc-feedback")
    actuator = CANActuator(config)
    try:
        actuator.configure()
        actuator.activate()
        assert np.all(np.isnan(actuator.feedback()))  # nothing reported yet
        drive.send(
            can.Message(
                arbitration_id=0x241,
                data=b"\x00\x00" + (-125).to_bytes(2, "little", signed=True),
                is_extended_id=False,
            )
        )
        deadline = time.monotonic() + 2.0
        while np.isnan(actuator.feedback()[0]) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert actuator.feedback()[0] == pytest.approx(-1.25) and np.isnan(actuator.feedback()[1])
        actuator.send(np.array([0.5, 0.5]))
        drive.send(can.Message(is_error_frame=True, arbitration_id=0x20000004))
        deadline = time.monotonic() + 2.0
        while actuator.fault is None and time.monotonic() < deadline:
            time.sleep(0.005)
        with pytest.raises(OSError, match="CAN actuator fault: a CAN error frame"):
            actuator.send(np.array([0.5, 0.5]))
        actuator.safe_stop(np.array([0.0, 0.0]))  # the stop still goes out
    finally:
        actuator.deactivate()
        drive.shutdown()


def test_a_loop_that_stops_sending_ends_in_the_drives_supervision_though_frames_are_resent(example) -> None:
    """The periodic task repeats the last frame, but only the loop advances its counter: a drive
    that supervises the counter goes to its safe state when the loop freezes (here the GIL is held)."""
    import sys

    can = pytest.importorskip("can", reason="python-can is in the [hardware] extra")
    from ssmpc.hardware.can_bus import CANActuator
    from ssmpc.hardware.testing import CounterSupervisedDrive

    values = _virtual(example, "ssmpc-resend", resend_period_s=0.005)
    for motor in values["actuator"]["motors"]:
        motor |= {"dlc": 8, "counter_offset": 7}
    config = parse_hardware_config(values, "hw.toml")
    drive = CounterSupervisedDrive(can.Bus(interface="virtual", channel="ssmpc-resend"), 0x141, 7, 0.1)
    actuator = CANActuator(config)
    interval = sys.getswitchinterval()
    try:
        actuator.configure()
        actuator.activate()
        for _ in range(10):  # the loop runs at 40 Hz
            actuator.send(np.array([1.0, 1.0]))
            time.sleep(0.025)
        assert drive.safe_at(time.monotonic()) is None  # supervised and happy
        frozen = time.monotonic()
        sys.setswitchinterval(10.0)
        while time.monotonic() - frozen < 0.5:
            pass  # a frozen loop: this process runs nothing else, the periodic thread included
        sys.setswitchinterval(interval)
        time.sleep(0.3)  # the periodic task resends the last frame, with the same counter
        resent = [stamp for stamp, _ in drive.frames if stamp > frozen + 0.5]
        actuator.safe_stop(np.array([0.0, 0.0]))
        time.sleep(0.05)
    finally:
        sys.setswitchinterval(interval)
        actuator.deactivate()
        drive.close()
        drive.bus.shutdown()
    assert len(resent) >= 10  # the frame is repeated ...
    fired = drive.safe_at(frozen + 0.8)
    assert fired is not None and frozen <= fired <= frozen + 0.1 + 0.05  # ... but the drive went safe
    counters = [data[7] for _, data in drive.frames]
    assert counters[-1] == 10 and sorted(set(counters)) == list(range(11))  # only sends advance it


# ---------------------------------------------------------------------------------------------- NDI
class ReplayDevice:
    """get_frame() like scikit-surgerynditracker's, replaying real poses (one tool)."""

    def __init__(self, positions: np.ndarray, repeat_every: int = 3, poor: tuple[int, ...] = (5,)) -> None:
        self.positions, self.repeat_every, self.poor = positions, repeat_every, poor
        self.calls, self.index = 0, 0

    def get_frame(self):
        self.calls += 1
        if self.calls % self.repeat_every == 0 or self.index >= len(self.positions):
            number = self.index  # the same frame again: the tracker has no new one yet
        else:
            self.index += 1
            number = self.index
        matrix = np.eye(4)
        matrix[:3, 3] = self.positions[max(number - 1, 0)]
        quality = 5.0 if number in self.poor else 0.2
        return [1], [time.time()], [number], [matrix], [quality]


def test_ndi_adapter_replays_real_poses_drops_poor_frames_and_skips_repeats(example, real_data) -> None:
    from ssmpc.hardware.ndi import NDIAuroraTracker

    decays, _ = real_data
    positions = decays[0].channels(["tip_x", "tip_y", "tip_z"])[:40] + np.array([10.0, 20.0, -30.0])
    values = copy.deepcopy(example)
    values["tracker"] |= {"rest_pose": [10.0, 20.0, -30.0], "poll_hz": 1000.0}
    tracker = NDIAuroraTracker(parse_hardware_config(values, "hw.toml"), device=ReplayDevice(positions))
    tracker.configure()
    tracker.activate()
    try:
        frames, after = [], 0
        while len(frames) < 30:
            new = tracker.wait_frames(after, 1.0)
            assert new, "the replay stopped delivering frames"
            frames += new
            after = new[-1].frame_number
    finally:
        tracker.deactivate()
    numbers = [f.frame_number for f in frames]
    assert numbers == list(range(1, len(frames) + 1))  # each tracker frame once, repeats never handed out
    assert tracker.repeated_frames >= 10
    assert not frames[4].valid and tracker.dropped_frames == 1  # quality 5 mm > max_error_mm
    got = np.array([f.measurement for f in frames if f.valid])
    expected = np.delete(positions[: len(frames)], 4, axis=0) - np.array([10.0, 20.0, -30.0])
    assert np.allclose(got, expected)  # the real poses back, rest pose subtracted


class PoseDevice:
    """get_frame() with given poses (4x4) and the tracker's own frame numbers."""

    def __init__(self, poses: list[np.ndarray], numbers: list[int]) -> None:
        self.poses, self.numbers, self.index = poses, numbers, 0

    def get_frame(self):
        k = min(self.index, len(self.poses) - 1)
        self.index += 1
        return [1], [0.0], [self.numbers[k]], [self.poses[k]], [0.1]


def _pose(position, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    matrix = np.eye(4)
    matrix[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # the coil axis (z) tilted toward x
    matrix[:3, 3] = position
    return matrix


def _ndi(example: dict, device: Any, **tracker) -> Any:
    from ssmpc.hardware.ndi import NDIAuroraTracker

    values = copy.deepcopy(example)
    values["tracker"] |= {"channels": ["tip_x", "tip_y", "tip_z", "tip2_x", "tip2_y", "tip2_z"]}
    values["tracker"] |= {"poll_hz": 2000.0, "rest_frames": 5} | tracker
    return NDIAuroraTracker(parse_hardware_config(values, "hw.toml"), device=device)


def _frames(tracker: Any, count: int) -> list[Any]:
    frames, after = [], 0
    while len(frames) < count:
        new = tracker.wait_frames(after, 1.0)
        assert new, "the device stopped delivering frames"
        frames += new
        after = new[-1].frame_number
    return frames


def test_ndi_rest_subtraction_keeps_the_coil_direction(example) -> None:
    rest = [_pose([100.0, 5.0, -30.0])] * 5
    rotated = [_pose([100.0, 5.0, -30.0], yaw_deg=10.0)] * 5
    tracker = _ndi(example, PoseDevice(rest + rotated, list(range(1, 11))), rest_pose="first")
    tracker.configure()
    tracker.activate()
    try:
        (frame,) = _frames(tracker, 1)[:1]
    finally:
        tracker.deactivate()
    np.testing.assert_allclose(tracker.rest, [100.0, 5.0, -30.0])  # the tip's rest position, recorded
    tip, tip2 = frame.measurement[:3], frame.measurement[3:]
    np.testing.assert_allclose(tip, 0.0, atol=1e-12)
    direction = tip - tip2  # spacing 1 mm along the tilted coil axis, not a change from rest
    np.testing.assert_allclose(
        direction, [np.sin(np.radians(10.0)), 0.0, np.cos(np.radians(10.0))], atol=1e-12
    )


def test_ndi_frame_numbers_follow_the_trackers_counter(example) -> None:
    numbers = [10, 12, 14, 20, 22]  # the device counts 2 per sample; it skipped two samples after 14
    tracker = _ndi(
        example, PoseDevice([_pose([0.0, 0.0, 0.0])] * 5, numbers), rest_pose="none", frame_number_step=2
    )
    tracker.configure()
    tracker.activate()
    try:
        frames = _frames(tracker, 5)
    finally:
        tracker.deactivate()
    assert [f.frame_number for f in frames] == [1, 2, 3, 6, 7]  # a gap, not a shift
    assert frames[3].timestamp == pytest.approx(5 * 0.025)  # the tracker's clock, not the host's


def test_ndi_refuses_a_rest_pose_taken_while_the_tip_moves(example) -> None:
    moving = [_pose([100.0 + k, 5.0, -30.0]) for k in range(10)]
    tracker = _ndi(example, PoseDevice(moving, list(range(1, 11))), rest_pose="first")
    tracker.configure()
    try:
        with pytest.raises(RuntimeError, match=r"the tip moved 2.00 mm .* `tracker.rest_still_mm` = 0.5"):
            tracker.activate()
    finally:
        tracker.deactivate()


def test_ndi_adapter_plumbing_on_the_dummy_tracker(example) -> None:
    pytest.importorskip("sksurgerynditracker", reason="scikit-surgerynditracker is in the [hardware] extra")
    from ssmpc.hardware.ndi import NDIAuroraTracker

    values = copy.deepcopy(example)
    values["tracker"] = {"kind": "dummy", "channels": ["tip_x", "tip_y", "tip_z"], "rest_pose": "none"}
    tracker = NDIAuroraTracker(parse_hardware_config(values, "hw.toml"))
    tracker.configure()
    tracker.activate()
    try:
        frames = tracker.wait_frames(0, 1.0)
        time.sleep(0.05)
        assert tracker.wait_frames(frames[-1].frame_number, 0.05) == []  # the dummy repeats frame 0
    finally:
        tracker.deactivate()
    assert len(frames) == 1 and not frames[0].valid  # the dummy's NaN pose is a dropped frame
    assert tracker.repeated_frames >= 3
    values["tracker"]["rest_pose"] = "first"
    values["runtime"] = {"first_frame_s": 0.2}
    tracker = NDIAuroraTracker(parse_hardware_config(values, "hw.toml"))
    tracker.configure()
    try:
        with pytest.raises(RuntimeError, match="only 0 valid frames of 20 within 0.2 s"):
            tracker.activate()  # no rest pose from a tracker that sees no tool
    finally:
        tracker.deactivate()


# ---------------------------------------------------------------------------------------------- SIL
def test_sil_server_streams_frames_at_the_tracker_rate_and_applies_the_safe_command() -> None:
    from ssmpc.hardware.sil import SILRig

    rig = SILRig(design="diamond_70A", seed=0, command_timeout_s=5.0)
    rig.tracker.configure()
    try:
        first = rig.tracker.wait_frames(0, 5.0)[-1]
        rig.actuator.send(np.full(4, 1.0))
        time.sleep(0.5)
        frames = rig.tracker.wait_frames(first.frame_number, 1.0)
        with rig.actuator._lock:  # a command's send interrupted by a signal handler on this thread
            rig.actuator.safe_stop(rig.input_lower)  # the safe line never waits for it
        sent = time.monotonic()
        time.sleep(0.1)
    finally:
        rig.tracker.deactivate()
    numbers = np.array([f.frame_number for f in frames])
    # the frame numbers count the server's periods (0.5 s at 40 Hz), lost ones included
    assert 16 <= numbers[-1] - first.frame_number <= 26 and np.all(np.diff(numbers) >= 1)
    assert frames[-1].true_measurement is not None and np.all(np.isfinite(frames[-1].true_measurement))
    assert rig.server_events and rig.server_events[0][0] == "safe"
    assert rig.server_events[0][1] - sent < rig.sample_period  # latched within one period
    assert not rig.running


def test_the_sil_drive_times_out_to_its_safe_state_while_the_client_holds_the_gil() -> None:
    """The last line of defence does not depend on the client's Python: the server's own command
    timeout puts it in its safe state while this process cannot run a single thread."""
    import sys

    from ssmpc.hardware.sil import SILRig

    rig = SILRig(design="diamond_70A", seed=0, command_timeout_s=0.2)
    rig.tracker.configure()
    interval = sys.getswitchinterval()
    try:
        rig.actuator.send(np.full(4, 2.0))
        sent = time.monotonic()
        sys.setswitchinterval(10.0)  # no other thread of this process runs while the loop spins
        while time.monotonic() - sent < 1.0:
            pass  # a frozen loop: no commands, no watchdog, no reader thread
        sys.setswitchinterval(interval)
        time.sleep(0.2)  # the reader thread catches up with the server's messages
    finally:
        sys.setswitchinterval(interval)
        rig.tracker.deactivate()
    events = [e for e in rig.server_events if e[0] == "timeout"]
    assert len(events) == 1 and 0.2 <= events[0][1] - sent < 0.2 + 0.5  # during the freeze
    assert not any(e[0] == "safe" for e in rig.server_events)  # nobody sent a safe command


def test_the_readme_rig_configuration_is_valid() -> None:
    import re

    from ssmpc.hardware.sil import SILRig

    readme = (EXAMPLE.parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("## On your own manipulator", 1)[1].split("\n## ", 1)[0]
    sil_block, rig_block = re.findall(r"```toml\n(.*?)```", section, flags=re.S)
    # the SIL configuration works as written, and is the example file's
    sil = parse_hardware_config(tomllib.loads(sil_block), "README.md")
    example = load_hardware_config(EXAMPLE.parent / "sil_rig.toml")
    assert sil.to_dict() | {"rig": {}} == example.to_dict() | {"rig": {}}  # the example also names itself
    assert SILRig(sil).design == "diamond_70A"
    assert "--config examples/sil_rig.toml" in section
    config = parse_hardware_config(tomllib.loads(rig_block), "README.md")
    config.check_model(RealModel())
    assert config.runtime["max_overruns"] == 8
    for key in ("template", "value_offset", "dlc", "counter_offset"):  # the README's core is the example's
        assert getattr(config.motors[0], key) == getattr(load_hardware_config(EXAMPLE).motors[0], key)


@pytest.mark.slow
def test_sil_tracking_matches_simulated_time(tmp_path_factory: pytest.TempPathFactory) -> None:
    """SSM-MPC on diamond_70A through the SIL path: within 10 % of the same run in simulated time."""
    from ssmpc.closed_loop import TrackingSettings, track
    from ssmpc.closed_loop.runtime import run_on_rig
    from ssmpc.datasets import read_trajectories
    from ssmpc.hardware.sil import SILRig
    from ssmpc.models.delay import fit_model
    from ssmpc.testbed import TestbedPlant, load_reference
    from ssmpc.testbed.protocols import collect_all

    folder = tmp_path_factory.mktemp("sil")
    collect_all("diamond_70A", folder, seed=0, quick=True, progress=False)
    decays, forced = (read_trajectories(folder / f"{name}.h5") for name in ("decays", "forced"))
    model, _ = fit_model("ssm", decays, forced, {"reference_encoder": "embedding"}, input_delay=1)
    plant = TestbedPlant("diamond_70A", seed=0)
    reference = load_reference("circle_4s", plant.design, seed=0)
    settings = TrackingSettings(r_weight=0.3, cost="tip")
    simulated = track(plant, model, reference, settings, duration=12.0, latency_s=plant.latency_s).metrics
    result, _ = run_on_rig(SILRig(design="diamond_70A", seed=0), model, reference, settings, duration=12.0)
    m = result.metrics
    assert m["frames_used_twice"] == 0 and m["safety_stop_reason"] == "end of run"
    assert abs(m["mean_error_mm"] / simulated["mean_error_mm"] - 1) < 0.10, (m["mean_error_mm"], simulated)
