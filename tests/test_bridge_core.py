"""Bridge pure pieces: wheel/motor unit conversions, left/right pairing of encoder frames, and BridgeCore: commands
forwarded at once, both wheels or neither, re-arming by policy, zeros once commands are stale."""

import itertools
import math
from typing import Any

import can
import pytest

from bridge.core import JOINTS, REARM_EVERY, BridgeCore
from bridge.count_guard import CountGuard
from bridge.wheel_state import LEFT, RIGHT, AxisUnits, WheelPairer
from trundle import topics
from trundle.config import load_config
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd


def test_units_round_trip_and_direction():
    u = AxisUnits(gear_ratio=10.0, direction=-1)
    assert u.wheel_rad(10.0) == pytest.approx(-2 * math.pi)  # 10 motor turns = 1 wheel turn, mirrored
    assert u.motor_turns(u.wheel_rad(3.7)) == pytest.approx(3.7)


def test_pairer_joins_one_left_and_one_right():
    p: WheelPairer[int] = WheelPairer(window=0.005)
    assert p.add(LEFT, 1.000, 10) is None
    pair = p.add(RIGHT, 1.001, 20)
    assert pair is not None and (pair.stamp, pair.left, pair.right) == (1.001, 10, 20)
    assert p.add(RIGHT, 1.010, 21) is None  # starts a new pair


def test_pairer_refuses_partners_outside_the_window():
    p: WheelPairer[int] = WheelPairer(window=0.005)
    p.add(LEFT, 1.000, 10)
    assert p.add(RIGHT, 1.020, 20) is None  # the lone left sample is too old: dropped
    assert p.dropped == 1
    pair = p.add(LEFT, 1.021, 11)
    assert pair is not None and (pair.left, pair.right) == (11, 20)


# ---- BridgeCore: forwarding, both wheels or neither, re-arming --------------------------------------------------


WATCHDOG = int(AxisError.WATCHDOG_TIMER_EXPIRED)


def heartbeat(node: int, state: AxisState, error: int = 0, stamp: float = 0.0) -> can.Message:
    arb, data = protocol.encode(node, Cmd.HEARTBEAT, Axis_Error=error, Axis_State=int(state), Motor_Error_Flag=0,
                                Encoder_Error_Flag=0, Controller_Error_Flag=0, Trajectory_Done_Flag=0)
    return can.Message(timestamp=stamp, arbitration_id=arb, data=data, is_extended_id=False)


def core(*overrides: str) -> BridgeCore:
    return BridgeCore(load_config(None, list(overrides)))


def hear(c: BridgeCore, now: float, left: tuple[AxisState, int], right: tuple[AxisState, int]) -> list[Any]:
    """Both axes' heartbeats read at monotonic `now`; the notes."""
    return c.on_frames([heartbeat(0, *left), heartbeat(1, *right)], 0.0, now).notes


def velocities(frames: list[Any]) -> dict[int, float]:
    """node -> Input_Vel [motor turns/s] of the Set_Input_Vel frames."""
    out = {}
    for f in frames:
        d = protocol.decode(f.arbitration_id, f.data)
        if d.cmd == Cmd.SET_INPUT_VEL:
            out[d.node_id] = float(d.signals["Input_Vel"])
    return out


def sent(frames: list[Any]) -> list[tuple[int, Cmd]]:
    return [(protocol.decode(f.arbitration_id, f.data).node_id, protocol.decode(f.arbitration_id, f.data).cmd)
            for f in frames]


CLOSED, IDLE = AxisState.CLOSED_LOOP_CONTROL, AxisState.IDLE
UP = (CLOSED, 0)


def command(c: BridgeCore, now: float, left: float = 1.0, right: float = 2.0, stamp: float = 123.25) -> list[Any]:
    frames, _notes = c.on_command(list(topics.WHEEL_JOINTS), [left, right], stamp, now)
    return frames


def test_joint_names_are_the_topics():
    assert JOINTS == topics.WHEEL_JOINTS


def test_commands_go_out_at_once_with_their_stamp_once_both_axes_are_up_and_zero_before():
    c = core()
    assert velocities(command(c, 0.0)) == {0: 0.0, 1: 0.0}  # not armed yet: zeros
    hear(c, 0.1, UP, UP)
    frames = command(c, 0.2, 1.0, 2.0)
    turns = 10.0 / (2 * math.pi)  # gear ratio 10, 1 rad/s at the wheel
    assert velocities(frames) == pytest.approx({0: 1.0 * turns, 1: 2.0 * turns})
    assert {f.stamp for f in frames} == {123.25}  # the encoder sample's instant, carried to the emulator


def test_an_axis_that_drops_out_stops_both_wheels_until_it_is_back():
    c = core()
    hear(c, 0.0, UP, UP)
    notes = hear(c, 1.0, UP, (IDLE, WATCHDOG))
    assert any("axis down: right_wheel_joint IDLE, WATCHDOG_TIMER_EXPIRED" in n.message for n in notes)
    assert velocities(command(c, 1.01)) == {0: 0.0, 1: 0.0}  # the left wheel is not driven alone
    level, message = c.status()
    assert level == "error" and "stalled" in message and "right_wheel_joint" in message
    assert c.counters["stalls"] == 1
    hear(c, 2.0, UP, UP)
    assert c.status() == ("ok", "running")
    assert velocities(command(c, 2.01, 1.0, 1.0))[0] > 0.0


def tick(c: BridgeCore, now: float, left: tuple[AxisState, int], right: tuple[AxisState, int],
         commanded: bool = True) -> tuple[list[Any], list[Any]]:
    """A moment of a live bus at `now`: the axes' heartbeats (they come every 0.1 s), a command from control if
    `commanded`, and what the clock calls for. (frames the clock sends, notes)."""
    notes = hear(c, now, left, right)
    if commanded:
        command(c, now)
    frames, more = c.due(now)
    return frames, notes + more


def test_a_watchdog_only_trip_is_re_armed_once_fresh_commands_flow():
    c = core()  # bridge.rearm = watchdog
    tick(c, 0.0, UP, UP)
    tick(c, 1.0, (IDLE, WATCHDOG), UP, commanded=False)
    frames, _ = tick(c, 1.2, (IDLE, WATCHDOG), UP, commanded=False)  # no fresh command: nothing to re-arm for
    assert (0, Cmd.SET_AXIS_STATE) not in sent(frames)
    frames, notes = tick(c, 1.3, (IDLE, WATCHDOG), UP)
    assert [s for s in sent(frames) if s[1] != Cmd.SET_INPUT_VEL] == [
        (0, Cmd.CLEAR_ERRORS), (0, Cmd.SET_CONTROLLER_MODE), (0, Cmd.SET_AXIS_STATE)]  # the left axis only
    assert any("re-arming left_wheel_joint" in n.message for n in notes)
    assert sent(tick(c, 1.3 + REARM_EVERY / 2, (IDLE, WATCHDOG), UP)[0]) == []  # not again before REARM_EVERY
    assert (0, Cmd.SET_AXIS_STATE) in sent(tick(c, 1.3 + REARM_EVERY, (IDLE, WATCHDOG), UP)[0])
    tick(c, 2.0, UP, UP)
    assert c.stall is None and velocities(command(c, 2.1))[0] > 0.0


def test_rearm_never_leaves_the_axis_down():
    c = core("bridge.rearm=never")
    tick(c, 0.0, UP, UP)
    _, notes = tick(c, 1.0, (IDLE, WATCHDOG), UP)
    assert any("bridge.rearm = never" in n.message for n in notes)
    for k in range(20):
        frames, _ = tick(c, 1.1 + 0.1 * k, (IDLE, WATCHDOG), UP)
        assert (0, Cmd.SET_AXIS_STATE) not in sent(frames)
        assert velocities(command(c, 1.1 + 0.1 * k)) == {0: 0.0, 1: 0.0}


def test_an_axis_with_another_error_is_not_re_armed_and_a_failing_one_is_given_up():
    c = core("bridge.startup_timeout=1.0")
    tick(c, 0.0, UP, UP)
    estop = (IDLE, int(AxisError.ESTOP_REQUESTED))
    said = []
    for k in range(10):
        frames, notes = tick(c, 1.0 + 0.1 * k, estop, UP)
        assert sent(frames) == []
        said += [n for n in notes if "not re-arming left_wheel_joint" in n.message]
    assert len(said) == 1 and "ESTOP_REQUESTED" in said[0].message  # said once, not at every attempt
    c2 = core("bridge.startup_timeout=1.0")
    tick(c2, 0.0, UP, UP)
    attempts, gave_up = 0, []
    for k in range(30):
        frames, notes = tick(c2, 1.0 + 0.1 * k, UP, (IDLE, WATCHDOG))
        attempts += (1, Cmd.SET_AXIS_STATE) in sent(frames)
        gave_up += [n for n in notes if "giving up" in n.message]
    assert attempts == 3 and len(gave_up) == 1  # 0, 0.5 and 1.0 s into the episode, then it says so once


def test_an_estop_waits_for_someone_to_clear_it_however_long_and_is_then_re_armed():
    c = core("bridge.startup_timeout=1.0")
    tick(c, 0.0, UP, UP)
    estop = (IDLE, int(AxisError.ESTOP_REQUESTED))
    for k in range(50):  # 5 s, far beyond bridge.startup_timeout: the bridge neither clears it nor gives up
        frames, notes = tick(c, 1.0 + 0.1 * k, estop, UP)
        assert (0, Cmd.CLEAR_ERRORS) not in sent(frames) and (0, Cmd.SET_AXIS_STATE) not in sent(frames)
        assert not any("giving up" in n.message for n in notes)
    frames, _notes = tick(c, 6.0, (IDLE, 0), UP)  # someone sent Clear_Errors: IDLE, no error
    assert (0, Cmd.SET_AXIS_STATE) in sent(frames)
    assert (1, Cmd.SET_AXIS_STATE) not in sent(frames)  # the right axis never went down


def test_stale_commands_turn_into_zeros_at_the_command_rate():
    c = core()  # command_timeout 0.1 s, command_rate_hz 100
    hear(c, 0.0, UP, UP)
    command(c, 1.0)
    assert c.due(1.05)[0] == []  # fresh: nothing from the clock
    assert c.next_deadline(1.05) == pytest.approx(1.1)
    zeros = c.due(1.1)[0]
    assert velocities(zeros) == {0: 0.0, 1: 0.0}
    assert c.due(1.105)[0] == [] and velocities(c.due(1.11)[0]) == {0: 0.0, 1: 0.0}


@pytest.mark.parametrize("policy", ["never", "watchdog"])
def test_a_stall_with_nothing_to_re_arm_for_leaves_the_clock_idle(policy):
    # The shell waits until next_deadline: a deadline of `now` while nothing can be done is a busy loop, which under
    # SCHED_FIFO starved the thread that handles the frames (the bridge fell seconds behind the bus).
    c = core(f"bridge.rearm={policy}")
    tick(c, 0.0, UP, UP)
    tick(c, 1.0, UP, (IDLE, 0), commanded=policy == "never")  # idled by another node: no error to clear
    now = 1.0 + 1e-3
    c.due(now)
    assert c.stall is not None and c.next_deadline(now) > now + 1e-3
    if policy == "watchdog":  # fresh commands: it does try, and then waits for the next attempt
        frames, _ = tick(c, 1.2, UP, (IDLE, WATCHDOG))
        assert (1, Cmd.SET_AXIS_STATE) in sent(frames) and c.next_deadline(1.2) > 1.2 + 1e-3


def test_error_rtr_and_foreign_frames_are_counted_and_never_decoded():
    c = BridgeCore(load_config(None, []))
    node = c.nodes[0]
    hb = can.Message(timestamp=1.0, arbitration_id=protocol.arbitration_id(node, Cmd.HEARTBEAT), data=bytes(8),
                     is_extended_id=False)
    frames = [can.Message(timestamp=1.0, is_error_frame=True),
              can.Message(timestamp=1.0, arbitration_id=hb.arbitration_id, is_remote_frame=True, is_extended_id=False),
              can.Message(timestamp=1.0, arbitration_id=protocol.arbitration_id(0x3F, Cmd.HEARTBEAT), data=bytes(8),
                          is_extended_id=False),
              can.Message(timestamp=1.0, arbitration_id=0x1ABCDE, data=bytes(8), is_extended_id=True)]
    d = c.on_frames(frames, 1.0, 10.0)
    assert d.statuses == [] and d.ticks == [] and d.states == []  # nothing of them acted on
    assert (c.counters.get("error_frames"), c.counters.get("rtr_frames"), c.counters.get("other_frames")) == (1, 1, 2)
    assert len(c.on_frames([hb], 1.1, 10.1).statuses) == 1  # the robot's own heartbeat still is


# ---- encoder count continuity (bridge.count_guard) ----------------------------------------------------------------


def counts_frame(node: int, shadow: int, cpr: int, stamp: float) -> can.Message:
    arb, data = protocol.encode(node, Cmd.GET_ENCODER_COUNT, Shadow_Count=shadow, Count_In_CPR=shadow % cpr)
    return can.Message(timestamp=stamp, arbitration_id=arb, data=data, is_extended_id=False)


def test_a_controller_reboot_restarting_the_counts_at_zero_does_not_reach_odometry_as_motion():
    """Counts restart at 0 on a reboot. The published ticks must go on from where they were, by the wheel's last step
    (held over the interval of the reboot), then follow the new counts; the jump is counted and logged."""
    c = core()
    cpr = c.cfg.robot.encoder_cpr
    step = (900, -400)  # counts per 10 ms per wheel: about 0.7 and 0.3 of robot.max_wheel_speed
    raw = [5_000_000, -2_000_000]  # far from 0: a long run
    published: list[tuple[int, int]] = []
    notes: list[Any] = []
    for k in range(40):
        t = 1.0 + 0.01 * k
        if k == 20:  # the controller reboots between frames 19 and 20: counts since power-on, 0.004 s of motion
            raw = [round(0.4 * step[0]), round(0.4 * step[1])]
        else:
            raw = [raw[0] + step[0], raw[1] + step[1]] if k else raw
        out = c.on_frames([counts_frame(0, raw[0], cpr, t), counts_frame(1, raw[1], cpr, t)], t, t)
        notes += out.notes
        published += [tk.shadow_count for tk in out.ticks]
        for tk in out.ticks:
            assert all(0 <= n < cpr and n == s % cpr for n, s in zip(tk.count_in_cpr, tk.shadow_count, strict=True))
    steps = [(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(published)]
    assert steps == [step] * 39  # not a single tick of the 5e6-count jump, and every step after it is the wheel's
    assert c.counters["count_jumps"] == 2  # one per wheel
    assert sum("jumped by" in n.message and n.level == "error" for n in notes) == 2


def test_counts_wrapping_around_int32_and_a_fast_wheel_are_not_jumps():
    c = core()
    cpr, robot = c.cfg.robot.encoder_cpr, c.cfg.robot
    fast = int(robot.max_wheel_speed * robot.gear_ratio / (2 * math.pi) * cpr * 0.01 * 1.5)  # 1.5x the bound
    raw = 2**31 - 3 * fast  # wraps to -2^31 within 3 frames
    shadows = []
    for k in range(8):
        t = 0.01 * k
        shadow = protocol_int32(raw + k * fast)
        out = c.on_frames([counts_frame(0, shadow, cpr, t), counts_frame(1, shadow, cpr, t)], t, t)
        shadows += [tk.shadow_count[0] for tk in out.ticks]
    assert shadows == [protocol_int32(raw + k * fast) for k in range(8)]  # forwarded untouched, across the wrap
    assert "count_jumps" not in c.counters


def protocol_int32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31


def test_one_corrupted_count_is_re_based_both_ways_and_costs_no_motion():
    g = CountGuard(max_counts_per_s=100_000, slack=100)
    out = [g.update(0.01 * k, 1000 * k)[0] for k in range(5)]
    bad, jump = g.update(0.05, 123_456_789)
    assert jump == 123_456_789 - 4000 and bad == 5000  # held at the wheel's step
    back = [g.update(0.01 * k, 1000 * k) for k in range(6, 9)]
    assert back[0][1] is not None  # the way back is a jump too
    assert out + [bad] + [b[0] for b in back] == [1000 * k for k in range(9)]
    with pytest.raises(ValueError):
        CountGuard(0.0, 1)
