"""The emulated two-axis controller over its CAN frames: state machine, watchdog, RTR, cyclic schedules, rejections.

Heartbeats are decoded with `struct` from the byte layout of the spec notes (Axis_Error u32 LE bytes 0-3, Axis_State
byte 4, flags at bits 40/48/56, trajectory done at bit 63), independently of the DBC the firmware encodes with.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_emu.axis import Axis
from firmware_emu.firmware import Firmware, Frame, GridSchedule
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd

LEFT, RIGHT = 0, 1
WATCHDOG = 0x800
ESTOP = 0x4000
INVALID_STATE = 0x1


class Heartbeat(NamedTuple):
    axis_error: int
    axis_state: int
    motor_flag: int
    encoder_flag: int
    controller_flag: int
    trajectory_done: int


def parse_heartbeat(data: bytes) -> Heartbeat:
    assert len(data) == 8
    error, state, b5, b6, b7 = struct.unpack("<IBBBB", data)
    return Heartbeat(error, state, (b5 >> 0) & 1, (b6 >> 0) & 1, (b7 >> 0) & 1, (b7 >> 7) & 1)


def split(frame: Frame) -> tuple[int, int]:
    return frame.arbitration_id >> 5, frame.arbitration_id & 0x1F


class Rig:
    """Drives a Firmware in fixed steps of sim time and records every frame it emits."""

    def __init__(self, cfg: Config | None = None) -> None:
        self.cfg = cfg or Config()
        self.fw = Firmware(self.cfg)
        self.dt = 1.0 / self.cfg.emulator.rate_hz
        self.k = 0
        self.log: list[tuple[float, Frame]] = []

    @property
    def now(self) -> float:
        return self.k * self.dt

    def send(self, node: int, cmd: Cmd, **signals: float) -> list[Frame]:
        arb, data = protocol.encode(node, cmd, **signals)
        return self.fw.handle_frame(arb, data, False, self.now)

    def raw(self, arb: int, data: bytes, is_rtr: bool = False) -> list[Frame]:
        return self.fw.handle_frame(arb, data, is_rtr, self.now)

    def rtr(self, node: int, cmd: Cmd) -> list[Frame]:
        return self.fw.handle_frame(protocol.arbitration_id(node, cmd), b"", True, self.now)

    def arm(self, node: int) -> None:
        self.send(node, Cmd.SET_AXIS_STATE, Axis_Requested_State=8)

    def vel(self, node: int, turns_s: float) -> list[Frame]:
        return self.send(node, Cmd.SET_INPUT_VEL, Input_Vel=turns_s, Input_Torque_FF=0.0)

    def run(self, seconds: float, feed: dict[int, float] | None = None, feed_period: float = 0.01) -> list[Frame]:
        """Step for `seconds`; with `feed`, send Set_Input_Vel to those nodes every feed_period (like the bridge)."""
        out: list[Frame] = []
        every = round(feed_period / self.dt)
        for _ in range(round(seconds / self.dt)):
            if feed and self.k % every == 0:
                for node, v in feed.items():
                    self.vel(node, v)
            self.k += 1
            frames = self.fw.step(self.dt, self.now)
            self.log.extend((self.now, f) for f in frames)
            out.extend(frames)
        return out

    def heartbeat(self, node: int) -> Heartbeat:
        (frame,) = self.rtr(node, Cmd.HEARTBEAT)
        assert frame.arbitration_id == (node << 5) | 0x01
        return parse_heartbeat(frame.data)

    def estimates(self, node: int) -> tuple[float, float]:
        (frame,) = self.rtr(node, Cmd.GET_ENCODER_ESTIMATES)
        return struct.unpack("<ff", frame.data)


def heartbeats(frames: list[Frame], node: int) -> list[Heartbeat]:
    return [parse_heartbeat(f.data) for f in frames if split(f) == (node, 0x01)]


# ---- state machine ---------------------------------------------------------------------------------------------


def test_power_on_state_is_idle_without_errors() -> None:
    rig = Rig()
    for node in (LEFT, RIGHT):
        hb = rig.heartbeat(node)
        assert hb == Heartbeat(0, 1, 0, 0, 0, 1)


def test_closed_loop_follows_set_input_vel_on_both_axes() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.arm(RIGHT)
    assert rig.heartbeat(LEFT).axis_state == 8 and rig.heartbeat(RIGHT).axis_state == 8
    rig.run(0.6, feed={LEFT: 5.0, RIGHT: -3.0})
    for node, target in ((LEFT, 5.0), (RIGHT, -3.0)):
        _, vel = rig.estimates(node)
        assert vel == pytest.approx(target, abs=0.05)
        assert rig.fw.drives[node].motor.omega / (2 * math.pi) == pytest.approx(target, rel=2e-3)
    assert rig.fw.counters["watchdog_expired"] == 0


def test_watchdog_expiry_sets_flag_goes_idle_and_heartbeat_reports_it() -> None:
    rig = Rig()
    timeout = rig.cfg.odrive.watchdog_timeout
    rig.arm(LEFT)
    rig.arm(RIGHT)
    rig.run(0.1, feed={RIGHT: 1.0})  # both fed at t = 0 by arming; the right axis keeps being fed
    before = rig.run(timeout - 0.1 - 0.01, feed={RIGHT: 1.0})  # up to 10 ms before the timeout
    assert rig.fw.left.axis.state == AxisState.CLOSED_LOOP_CONTROL
    assert all(hb.axis_error == 0 and hb.axis_state == 8 for hb in heartbeats(before, LEFT))
    after = rig.run(0.2, feed={RIGHT: 1.0})
    assert rig.fw.left.axis.state == AxisState.IDLE
    assert rig.fw.left.axis.error & AxisError.WATCHDOG_TIMER_EXPIRED
    reports = heartbeats(after, LEFT)
    assert reports, "heartbeats keep coming after expiry"
    assert reports[-1].axis_error & WATCHDOG and reports[-1].axis_state == 1
    assert rig.heartbeat(LEFT).axis_error == WATCHDOG
    # The fed axis is unaffected, and the expiry is counted and reported once.
    assert rig.fw.right.axis.state == AxisState.CLOSED_LOOP_CONTROL
    assert rig.fw.counters["watchdog_expired"] == 1
    kinds = [e.kind for e in rig.fw.drain_events()]
    assert kinds.count("watchdog_expired") == 1
    # The expiry happened within one step after the timeout.
    t_fault = next(t for t, f in rig.log if split(f) == (LEFT, 1) and parse_heartbeat(f.data).axis_error)
    assert timeout < t_fault <= timeout + rig.cfg.odrive.heartbeat_period + rig.dt


def test_idle_axis_coasts_to_a_stop_after_watchdog() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.run(0.5, feed={LEFT: 8.0})
    assert rig.fw.left.motor.omega > 0
    rig.run(0.5)  # no feed: expires after 0.2 s, then coasts under friction
    assert rig.fw.left.axis.state == AxisState.IDLE
    rig.run(5.0)
    assert rig.fw.left.motor.omega == 0.0
    assert rig.estimates(LEFT)[1] == 0.0


def test_clear_errors_then_closed_loop_rearms() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.run(0.5)  # watchdog expires
    assert rig.heartbeat(LEFT).axis_error == WATCHDOG
    rig.arm(LEFT)  # refused while the error is present: INVALID_STATE is added, the axis stays idle
    hb = rig.heartbeat(LEFT)
    assert hb.axis_state == 1 and hb.axis_error == WATCHDOG | INVALID_STATE
    assert rig.fw.counters["rejected_axis_state"] == 1
    rig.send(LEFT, Cmd.CLEAR_ERRORS)
    assert rig.heartbeat(LEFT) == Heartbeat(0, 1, 0, 0, 0, 1)  # cleared, still idle
    rig.arm(LEFT)
    assert rig.heartbeat(LEFT).axis_state == 8
    rig.run(0.5, feed={LEFT: 2.0})
    assert rig.heartbeat(LEFT) == Heartbeat(0, 8, 0, 0, 0, 1)
    assert rig.estimates(LEFT)[1] == pytest.approx(2.0, abs=0.05)


def test_rearmed_axis_does_not_resume_a_stale_command() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.run(0.3, feed={LEFT: 6.0})
    rig.send(LEFT, Cmd.ESTOP)
    rig.send(LEFT, Cmd.CLEAR_ERRORS)
    rig.arm(LEFT)
    assert rig.fw.left.axis.input_vel == 0.0
    assert rig.fw.left.axis.pi.integrator == 0.0


def test_estop_sets_flag_and_goes_idle() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.arm(RIGHT)
    rig.run(0.3, feed={LEFT: 4.0, RIGHT: 4.0})
    rig.send(LEFT, Cmd.ESTOP)
    hb = rig.heartbeat(LEFT)
    assert hb.axis_state == 1 and hb.axis_error == ESTOP
    assert rig.fw.left.axis.current == 0.0
    assert rig.heartbeat(RIGHT).axis_state == 8  # per axis
    frames = rig.run(0.1, feed={LEFT: 4.0, RIGHT: 4.0})  # commands to an estopped axis do not move it
    assert rig.fw.left.axis.state == AxisState.IDLE
    assert heartbeats(frames, LEFT)[-1].axis_error == ESTOP
    assert rig.fw.counters["estop"] == 1


def test_set_axis_state_idle_and_unsupported_states() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.send(LEFT, Cmd.SET_AXIS_STATE, Axis_Requested_State=1)
    assert rig.heartbeat(LEFT) == Heartbeat(0, 1, 0, 0, 0, 1)
    rig.arm(LEFT)
    rig.send(LEFT, Cmd.SET_AXIS_STATE, Axis_Requested_State=3)  # FULL_CALIBRATION_SEQUENCE: not emulated
    hb = rig.heartbeat(LEFT)
    assert hb.axis_state == 1 and hb.axis_error == INVALID_STATE
    assert rig.fw.counters["rejected_axis_state"] == 1


def test_set_controller_mode_accepts_velocity_only() -> None:
    rig = Rig()
    rig.send(LEFT, Cmd.SET_CONTROLLER_MODE, Control_Mode=3, Input_Mode=1)  # position control
    rig.send(LEFT, Cmd.SET_CONTROLLER_MODE, Control_Mode=2, Input_Mode=5)  # trap traj input mode
    assert rig.fw.counters["rejected_controller_mode"] == 2
    axis = rig.fw.left.axis
    assert axis.control_mode == protocol.ControlMode.VELOCITY_CONTROL
    assert axis.input_mode == protocol.InputMode.PASSTHROUGH
    assert axis.state == AxisState.IDLE and axis.error == 0
    rig.send(LEFT, Cmd.SET_CONTROLLER_MODE, Control_Mode=2, Input_Mode=2)
    assert axis.input_mode == protocol.InputMode.VEL_RAMP
    assert rig.fw.counters["rejected_controller_mode"] == 2


def test_vel_ramp_limits_the_setpoint_slope() -> None:
    rig = Rig()
    ramp = rig.cfg.emulator.vel_ramp_rate_turns_s2
    rig.send(LEFT, Cmd.SET_CONTROLLER_MODE, Control_Mode=2, Input_Mode=2)
    rig.arm(LEFT)
    rig.vel(LEFT, 15.0)
    setpoints = []
    for _ in range(100):
        rig.run(rig.dt, feed=None)
        setpoints.append(rig.fw.left.axis.vel_setpoint)
    steps = [b - a for a, b in zip([0.0, *setpoints[:-1]], setpoints, strict=True)]
    assert max(steps) == pytest.approx(ramp * rig.dt)
    assert setpoints[-1] == pytest.approx(min(15.0, ramp * 100 * rig.dt))


def test_set_limits_caps_speed_and_current() -> None:
    rig = Rig()
    rig.send(LEFT, Cmd.SET_LIMITS, Velocity_Limit=2.0, Current_Limit=1.5)
    rig.arm(LEFT)
    peak = 0.0
    for _ in range(80):
        rig.run(0.01, feed={LEFT: 10.0})
        peak = max(peak, abs(rig.fw.left.axis.current))
    assert peak == pytest.approx(1.5)
    assert rig.fw.left.motor.omega / (2 * math.pi) == pytest.approx(2.0, rel=5e-3)
    rig.send(LEFT, Cmd.SET_LIMITS, Velocity_Limit=float("nan"), Current_Limit=1.0)
    rig.send(LEFT, Cmd.SET_LIMITS, Velocity_Limit=3.0, Current_Limit=-1.0)
    assert rig.fw.counters["rejected_limits"] == 2
    assert rig.fw.left.axis.vel_limit == 2.0 and rig.fw.left.axis.current_limit == 1.5


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e9])
def test_garbage_input_vel_is_rejected_counted_and_does_not_feed(bad: float) -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.run(0.3, feed={LEFT: 3.0})
    frames = rig.run(0.3, feed={LEFT: bad})
    axis = rig.fw.left.axis
    assert rig.fw.counters["rejected_input_vel"] == 30
    assert math.isfinite(rig.fw.left.motor.omega)
    # The last good command was kept until the watchdog, starved of valid commands, stopped the axis.
    assert axis.state == AxisState.IDLE and axis.error == AxisError.WATCHDOG_TIMER_EXPIRED
    assert heartbeats(frames, LEFT)[-1].axis_error == WATCHDOG
    events = [e for e in rig.fw.drain_events() if e.kind == "rejected_input_vel"]
    assert len(events) == 30 and all(e.node_id == LEFT for e in events)


def test_torque_feedforward_nan_is_rejected() -> None:
    rig = Rig()
    rig.send(LEFT, Cmd.SET_INPUT_VEL, Input_Vel=1.0, Input_Torque_FF=float("nan"))
    assert rig.fw.counters["rejected_input_vel"] == 1
    assert rig.fw.left.axis.input_vel == 0.0


def test_reboot_resets_both_axes_and_counts() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.arm(RIGHT)
    rig.run(0.3, feed={LEFT: 5.0, RIGHT: 5.0})
    rig.send(RIGHT, Cmd.ESTOP)
    rig.send(LEFT, Cmd.SET_LIMITS, Velocity_Limit=1.0, Current_Limit=1.0)
    assert rig.fw.left.encoder.counts > 0
    rig.send(RIGHT, Cmd.REBOOT)
    for node in (LEFT, RIGHT):
        assert rig.heartbeat(node) == Heartbeat(0, 1, 0, 0, 0, 1)
        (count,) = rig.rtr(node, Cmd.GET_ENCODER_COUNT)
        assert struct.unpack("<ii", count.data) == (0, 0)
    assert rig.fw.left.axis.vel_limit == rig.cfg.emulator.vel_limit_turns_s
    assert rig.fw.counters["reboots"] == 1


# ---- RTR, foreign and malformed frames ----------------------------------------------------------------------


def test_rtr_requests_are_answered_immediately() -> None:
    rig = Rig()
    rig.arm(RIGHT)
    rig.run(0.3, feed={RIGHT: 4.0})
    enc = rig.fw.right.encoder
    (est,) = rig.rtr(RIGHT, Cmd.GET_ENCODER_ESTIMATES)
    assert est.arbitration_id == (RIGHT << 5) | 0x09
    pos, vel = struct.unpack("<ff", est.data)
    assert (pos, vel) == (pytest.approx(enc.pos_estimate, rel=1e-6), pytest.approx(enc.vel_estimate, rel=1e-6))
    (cnt,) = rig.rtr(RIGHT, Cmd.GET_ENCODER_COUNT)
    assert cnt.arbitration_id == (RIGHT << 5) | 0x0A
    shadow, in_cpr = struct.unpack("<ii", cnt.data)
    assert shadow == enc.counts and in_cpr == enc.counts % rig.cfg.robot.encoder_cpr
    assert pos == pytest.approx(shadow / rig.cfg.robot.encoder_cpr, abs=5 / rig.cfg.robot.encoder_cpr)
    (bus,) = rig.rtr(RIGHT, Cmd.GET_BUS_VOLTAGE_CURRENT)
    assert bus.arbitration_id == (RIGHT << 5) | 0x17
    volts, amps = struct.unpack("<ff", bus.data)
    assert volts == pytest.approx(rig.cfg.emulator.bus_voltage)
    motor = rig.fw.right.motor
    assert amps == pytest.approx(motor.torque * motor.omega / volts, rel=1e-5)
    assert amps > 0
    (hb,) = rig.rtr(RIGHT, Cmd.HEARTBEAT)
    assert parse_heartbeat(hb.data).axis_state == 8


def test_rtr_for_a_command_is_counted_not_answered() -> None:
    rig = Rig()
    assert rig.rtr(LEFT, Cmd.SET_INPUT_VEL) == []
    assert rig.fw.counters["bad_frames"] == 1


def test_frames_for_other_nodes_are_ignored() -> None:
    rig = Rig()
    other = 5
    assert rig.send(other, Cmd.SET_AXIS_STATE, Axis_Requested_State=8) == []
    assert rig.rtr(other, Cmd.HEARTBEAT) == []
    assert rig.raw((other << 5) | 0x1F, b"\x00" * 8) == []  # unknown cmd of another node: not our business
    assert rig.fw.counters["ignored_other_node"] == 3
    assert rig.fw.counters["bad_frames"] == 0
    assert rig.heartbeat(LEFT).axis_state == 1 and rig.heartbeat(RIGHT).axis_state == 1


@pytest.mark.parametrize(("arb", "data"), [
    ((LEFT << 5) | 0x0D, b"\x00\x00\x80\x3f"),  # Set_Input_Vel with 4 of 8 bytes
    ((LEFT << 5) | 0x1F, b"\x00" * 8),  # unknown cmd_id
    ((LEFT << 5) | 0x07, b""),  # Set_Axis_State without payload
])
def test_malformed_frames_are_counted_and_reported(arb: int, data: bytes) -> None:
    rig = Rig()
    assert rig.raw(arb, data) == []
    assert rig.fw.counters["bad_frames"] == 1
    (event,) = rig.fw.drain_events()
    assert event.kind == "bad_frames" and event.node_id == LEFT
    assert rig.heartbeat(LEFT).axis_state == 1


def test_extended_and_foreign_direction_frames() -> None:
    rig = Rig()
    assert rig.fw.handle_frame(0x18FF0001, b"\x00" * 8, False, 0.0, is_extended=True) == []
    assert rig.fw.counters["ignored_extended"] == 1
    arb, data = protocol.encode(LEFT, Cmd.HEARTBEAT, Axis_Error=0, Axis_State=8, Motor_Error_Flag=0,
                                Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=1)
    assert rig.raw(arb, data) == []  # a heartbeat from another device with our node id
    assert rig.fw.counters["unexpected_frames"] == 1
    assert rig.heartbeat(LEFT).axis_state == 1


# ---- cyclic schedule --------------------------------------------------------------------------------------------


def test_cyclic_frame_counts_over_one_second() -> None:
    rig = Rig()
    frames = rig.run(1.0)
    for node in (LEFT, RIGHT):
        cmds = [cmd for n, cmd in map(split, frames) if n == node]
        assert cmds.count(0x09) == 100
        assert cmds.count(0x0A) == 100
        assert cmds.count(0x01) == 10
    assert {split(f)[1] for f in frames} == {0x01, 0x09, 0x0A}
    assert all(len(f.data) == 8 for f in frames)
    assert rig.fw.counters["tx_frames"] == len(frames)


def test_cyclic_frames_sit_on_a_fixed_grid_without_drift() -> None:
    rig = Rig()
    rig.run(20.0)
    hb_times = [t for t, f in rig.log if split(f) == (LEFT, 0x01)]
    enc_times = [t for t, f in rig.log if split(f) == (RIGHT, 0x09)]
    assert len(hb_times) == 200 and len(enc_times) == 2000
    assert all(t == pytest.approx((i + 1) * 0.1, abs=1e-9) for i, t in enumerate(hb_times))
    assert all(t == pytest.approx((i + 1) * 0.01, abs=1e-9) for i, t in enumerate(enc_times))


def test_grid_schedule_does_not_replay_skipped_points() -> None:
    sched = GridSchedule(0.1)
    assert not sched.due(0.05)
    assert sched.due(0.1)
    assert not sched.due(0.15)
    assert sched.due(0.55)  # a jump over several grid points fires once and realigns
    assert not sched.due(0.59)
    assert sched.due(0.6)


# ---- whole controller ---------------------------------------------------------------------------------------


def test_equal_commands_drive_the_plant_straight() -> None:
    rig = Rig()
    rig.arm(LEFT)
    rig.arm(RIGHT)
    rig.run(1.0, feed={LEFT: 5.0, RIGHT: 5.0})
    pose = rig.fw.plant.pose
    r, n = rig.cfg.robot.wheel_radius, rig.cfg.robot.gear_ratio
    assert pose.y == pytest.approx(0.0, abs=1e-12) and pose.theta == pytest.approx(0.0, abs=1e-12)
    assert pose.x == pytest.approx(r * rig.fw.left.motor.angle / n, rel=1e-9)
    assert rig.fw.plant.twist.v == pytest.approx(r * 2 * math.pi * 5.0 / n, rel=2e-3)


def test_the_firmware_is_deterministic() -> None:
    a, b = Rig(), Rig()
    for rig in (a, b):
        rig.arm(LEFT)
        rig.arm(RIGHT)
        rig.run(0.5, feed={LEFT: 3.0, RIGHT: -1.0})
    assert a.log == b.log
    assert a.fw.plant.pose == b.fw.plant.pose


def test_axis_works_without_firmware() -> None:
    axis = Axis(3, Config().emulator)
    assert axis.request_state(8, 0.0)
    assert axis.update(0.1, 1e-3, 0.0, 0.04) == 0.0  # no command yet: zero setpoint, no current
    assert axis.set_input_vel(1.0, 0.0, 0.1)
    assert axis.update(0.101, 1e-3, 0.0, 0.04) > 0.0
    assert not axis.set_input_vel(float("nan"), 0.0, 0.2)


def test_integrating_quiet_steps_at_once_is_stepping_them_one_by_one() -> None:
    """Firmware.integrate (what the process runs between output instants) is Firmware.step without its schedules:
    the same state, bit for bit, and the same frames at the output instants."""
    a, b = Rig(), Rig()
    for rig in (a, b):
        rig.arm(LEFT)
        rig.arm(RIGHT)
    every = round(a.cfg.odrive.encoder_period / a.dt)
    for _ in range(30):  # 30 encoder periods, a command at the start of each (the watchdog stays fed)
        for rig in (a, b):
            rig.vel(LEFT, 4.0)
            rig.vel(RIGHT, -2.5)
        a.run(every * a.dt)
        b.fw.integrate(b.dt, b.k, every - 1)
        b.k += every
        b.log.extend((b.now, f) for f in b.fw.step(b.dt, b.now))
    assert a.log == b.log and len(a.log) > 100
    assert a.fw.plant.pose == b.fw.plant.pose and a.fw.steps == b.fw.steps
    for da, db in zip(a.fw.drives.values(), b.fw.drives.values(), strict=True):
        assert (da.motor.omega, da.motor.angle, da.encoder.counts, da.axis.pi.integrator) == \
            (db.motor.omega, db.motor.angle, db.encoder.counts, db.axis.pi.integrator)


@settings(max_examples=300, deadline=None)
@given(pos=st.floats(allow_nan=True, allow_infinity=True), vel=st.floats(allow_nan=True, allow_infinity=True),
       counts=st.integers(min_value=-(1 << 40), max_value=1 << 40),
       error=st.sampled_from([0, 0x800, 0x4000, 0x4801]), state=st.sampled_from([1, 8]))
def test_cyclic_frames_are_the_dbc_bytes(pos: float, vel: float, counts: int, error: int, state: int) -> None:
    """The emulator's fast cyclic frames (compiled layouts, heartbeats encoded once per state) are what
    protocol.encode gives for the same values; values it refuses are reported as encode errors, never sent."""
    fw = Firmware(Config())
    drive = fw.left
    drive.encoder._pos, drive.encoder._vel, drive.encoder.counts = pos * drive.encoder.cpr, vel * drive.encoder.cpr, \
        counts
    drive.axis.error, drive.axis.state = protocol.AxisError(error), protocol.AxisState(state)
    frames = [fw._heartbeat_frame(drive), fw._heartbeat_frame(drive), *fw._encoder_frames(drive)]
    expected: list[tuple[int, bytes] | None] = []
    for cmd, signals in ((Cmd.HEARTBEAT, {"Axis_Error": error, "Axis_State": state, "Motor_Error_Flag": 0,
                                          "Encoder_Error_Flag": 0, "Controller_Error_Flag": 0,
                                          "Trajectory_Done_Flag": 1}),) * 2 + (
            (Cmd.GET_ENCODER_ESTIMATES, {"Pos_Estimate": drive.encoder.pos_estimate,
                                         "Vel_Estimate": drive.encoder.vel_estimate}),
            (Cmd.GET_ENCODER_COUNT, {"Shadow_Count": drive.encoder.shadow_count,
                                     "Count_In_CPR": drive.encoder.count_in_cpr})):
        try:
            expected.append(protocol.encode(drive.node_id, cmd, **signals))
        except Exception:
            expected.append(None)
    assert frames == expected
    assert fw.counters["encode_errors"] == expected.count(None)
