"""The bridge's core: decoding the two ODrive axes' frames, forwarding wheel commands, and arming (pure).

Frames, commands and time go in; the messages to publish, the frames to send and the lines to log come out. Both
wheels or neither: an axis that drops out stalls both. The shell (`bridge.node`) calls this under one lock.
Details: docs/can-bridge.md#core
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from bridge.backlog import lag, newest_per_id
from bridge.bus_health import BusHealth, Change
from bridge.count_guard import CountGuard
from bridge.wheel_state import LEFT, RIGHT, AxisUnits, WheelPairer
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import (
    AxisError,
    AxisState,
    Cmd,
    ControlMode,
    InputMode,
    ProtocolError,
    error_names,
    state_name,
)

JOINTS = ("left_wheel_joint", "right_wheel_joint")  # = trundle.topics.WHEEL_JOINTS, the order of every message
CAUGHT_UP_AFTER = 5.0  # [s] of frames in time before falling behind again counts as a new episode
REARM_EVERY = 0.5  # [s] between re-arming attempts
REARM_POLICIES = ("watchdog", "never")
COUNT_JUMP_SPEED = 4.0  # x robot.max_wheel_speed: faster than this between two count frames, the count is not motion


class Out(NamedTuple):
    """A frame to send: arbitration id, payload, and the stamp it carries (0.0: the send time)."""

    arbitration_id: int
    data: bytes
    stamp: float = 0.0


class Ticks(NamedTuple):
    stamp: float
    shadow_count: tuple[int, int]
    count_in_cpr: tuple[int, int]


class WheelState(NamedTuple):
    stamp: float
    position: tuple[float, float]  # [rad]
    velocity: tuple[float, float]  # [rad/s]


class AxisStatus(NamedTuple):
    side: int
    stamp: float
    error: int
    state: int
    flags: dict[str, int]


class Note(NamedTuple):
    """A line for the log: level "info", "warning" or "error", the counter it bumps ("" for none), the text."""

    level: str
    counter: str
    message: str


class Decoded(NamedTuple):
    """What one batch of received frames gives: messages to publish, the frames to mirror on can/rx (all but those
    shed), how many were shed, and the log lines."""

    ticks: list[Ticks]
    states: list[WheelState]
    statuses: list[AxisStatus]
    mirrored: list[Any]
    shed: int
    notes: list[Note]


class BridgeCore:
    def __init__(self, cfg: Config) -> None:
        robot, b = cfg.robot, cfg.bridge
        self.cfg = cfg
        self.nodes = (robot.left.node_id, robot.right.node_id)
        self.units = (AxisUnits(robot.gear_ratio, robot.left.direction),
                      AxisUnits(robot.gear_ratio, robot.right.direction))
        self.estimates: WheelPairer[tuple[float, float]] = WheelPairer(b.pair_window)
        self.counts: WheelPairer[tuple[int, int]] = WheelPairer(b.pair_window)
        max_counts_per_s = COUNT_JUMP_SPEED * robot.max_wheel_speed * robot.gear_ratio / (2 * math.pi) * \
            robot.encoder_cpr
        self.count_guards = (CountGuard(max_counts_per_s, robot.encoder_cpr),
                             CountGuard(max_counts_per_s, robot.encoder_cpr))  # slack: one motor turn
        self.axis_state = [int(AxisState.UNDEFINED)] * 2
        self.axis_error = [0, 0]
        self.heartbeat_seen = False
        self.health = BusHealth(b.bus_silence_timeout)
        self.armed = False  # both axes reached CLOSED_LOOP_CONTROL once (bring-up done)
        self.stall: str | None = None  # why both wheels are held at zero, None while driving
        self.last_stall = ""  # the newest stall's reason, kept once it is over (for the run's summary)
        self.command: tuple[float, float] | None = None  # [rad/s] left, right
        self.command_at = -math.inf  # arrival of the newest command [s, the shell's monotonic clock]
        self.next_zero = -math.inf  # when the next stale-guard zeros are due
        self.zero_period = 1.0 / b.command_rate_hz
        self.rearm_since: float | None = None  # start of the current re-arming episode
        self.next_rearm = -math.inf
        self.gave_up: set[int] = set()
        self.refused: set[int] = set()
        self._behind: tuple[float, float, int] | None = None  # (since, last seen behind, frames shed)
        self.counters: dict[str, int] = {}

    def _count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def _note(self, level: str, counter: str, message: str) -> Note:
        if counter:
            self._count(counter)
        return Note(level, counter, message)

    # ---- commands ------------------------------------------------------------------------------------------------
    def on_command(self, names: list[str], velocities: list[float], stamp: float, now: float) -> tuple[
            list[Out], list[Note]]:
        """A wheel command (sensor_msgs/JointState names and velocity [rad/s]) arriving at `now`: the Set_Input_Vel
        frames to send at once (zeros while stalled or not yet armed), and log lines."""
        notes: list[Note] = []
        try:
            speeds = [float(velocities[names.index(n)]) for n in JOINTS]
        except (ValueError, IndexError):
            return [], [self._note("error", "bad_command",
                             f"wheel command without velocities for {JOINTS[0]}/{JOINTS[1]}: names {names}")]
        if not all(math.isfinite(s) for s in speeds):
            return [], [self._note("error", "bad_command", f"rejecting non-finite wheel command {speeds}")]
        limit = self.cfg.robot.max_wheel_speed
        if any(abs(s) > limit * (1 + 1e-9) for s in speeds):  # not for the last-bit rounding of a saturated command
            notes.append(self._note("warning", "clamped_command",
                              f"wheel command {speeds} exceeds robot.max_wheel_speed={limit:.3f} rad/s: clamped"))
            speeds = [max(-limit, min(limit, s)) for s in speeds]
        self.command, self.command_at = (speeds[0], speeds[1]), now
        self.next_zero = now + self.cfg.bridge.command_timeout
        self._count("commands")
        return self.set_input_vel(speeds[0], speeds[1], stamp), notes

    def driving(self) -> bool:
        return self.armed and self.stall is None

    def set_input_vel(self, left: float, right: float, stamp: float = 0.0) -> list[Out]:
        """Set_Input_Vel for both axes, [rad/s] at the wheels; zeros unless both axes are up and driving."""
        if not self.driving():
            left = right = 0.0
        out = []
        for side, speed in ((LEFT, left), (RIGHT, right)):
            arb, data = protocol.encode(self.nodes[side], Cmd.SET_INPUT_VEL,
                                        Input_Vel=self.units[side].motor_turns(speed), Input_Torque_FF=0.0)
            out.append(Out(arb, data, stamp))
        return out

    def fresh_command(self, now: float) -> bool:
        return now - self.command_at <= self.cfg.bridge.command_timeout

    def due(self, now: float) -> tuple[list[Out], list[Note]]:
        """What the clock calls for at `now`: zeros while commands are stale, re-arming frames, a bus-silence fault."""
        out: list[Out] = []
        notes = self._link(self.health.check(now), now)
        if not self.fresh_command(now) and now >= self.next_zero:
            if self.command is not None and self.armed:
                self._count("stale_command_ticks")
            out += self.set_input_vel(0.0, 0.0)
            later = self.next_zero + self.zero_period
            self.next_zero = later if later > now else now + self.zero_period  # behind: on from now, no burst
        rearm, rearm_notes = self._rearm(now)
        return out + rearm, notes + rearm_notes

    def next_deadline(self, now: float) -> float:
        """When `due` next has something to do [s, monotonic]: a bound for the shell's wait."""
        deadline = max(self.next_zero, self.command_at + self.cfg.bridge.command_timeout)
        if self._may_rearm(now):  # only then: a stall that waits for a person (or for commands) is no reason to spin
            deadline = min(deadline, max(now, self.next_rearm))
        return min(deadline, now + self.health.silence_timeout / 2)

    # ---- arming --------------------------------------------------------------------------------------------------
    def arm_frames(self, side: int) -> list[Out]:
        node = self.nodes[side]
        mode = InputMode[self.cfg.bridge.input_mode]
        return [Out(*protocol.encode(node, Cmd.CLEAR_ERRORS)),
                Out(*protocol.encode(node, Cmd.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.VELOCITY_CONTROL),
                                     Input_Mode=int(mode))),
                Out(*protocol.encode(node, Cmd.SET_AXIS_STATE,
                                     Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL)))]

    def enable_frames(self) -> list[Out]:
        return self.arm_frames(LEFT) + self.arm_frames(RIGHT)

    def disable_frames(self) -> list[Out]:
        out = self.set_input_vel(0.0, 0.0)
        for node in self.nodes:
            out.append(Out(*protocol.encode(node, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.IDLE))))
        return out

    def closed_loop(self, side: int) -> bool:
        return self.axis_state[side] == AxisState.CLOSED_LOOP_CONTROL and self.axis_error[side] == 0

    def both_closed_loop(self) -> bool:
        return self.closed_loop(LEFT) and self.closed_loop(RIGHT)

    def _update_stall(self, notes: list[Note]) -> None:
        if not self.armed:
            if self.both_closed_loop():
                self.armed = True
            return
        down = [s for s in (LEFT, RIGHT) if not self.closed_loop(s)]
        if down and self.stall is None:
            self.stall = self.last_stall = "; ".join(f"{JOINTS[s]} {state_name(self.axis_state[s])}, "
                                                     f"{error_names(self.axis_error[s], sep='|')}" for s in down)
            policy = self.cfg.bridge.rearm
            then = ("re-arming once fresh commands flow (bridge.rearm = watchdog) if the watchdog expiry is its only "
                    "error" if policy == "watchdog" else "not re-arming (bridge.rearm = never): restart the bridge")
            notes.append(self._note("error", "stalls", f"axis down: {self.stall}. Both wheels commanded zero; {then}"))
        elif not down and self.stall is not None:
            notes.append(self._note("info", "", f"both axes in CLOSED_LOOP_CONTROL again after: {self.stall}"))
            self.stall = None
            self.rearm_since = None
            self.gave_up.clear()
            self.refused.clear()

    def _may_rearm(self, now: float) -> bool:
        return (self.stall is not None and self.cfg.bridge.rearm == "watchdog" and not self.health.faulted
                and self.fresh_command(now))

    def _rearm(self, now: float) -> tuple[list[Out], list[Note]]:
        if not self._may_rearm(now) or now < self.next_rearm:
            return [], []
        self.next_rearm = now + REARM_EVERY
        if self.rearm_since is None:
            self.rearm_since = now
        out: list[Out] = []
        notes: list[Note] = []
        waiting = False
        for side in (LEFT, RIGHT):
            if self.closed_loop(side) or side in self.gave_up:
                continue
            node, error = self.nodes[side], self.axis_error[side]
            if error & ~int(AxisError.WATCHDOG_TIMER_EXPIRED):
                waiting = True
                if side not in self.refused:
                    self.refused.add(side)
                    notes.append(self._note("error", "", f"not re-arming {JOINTS[side]} (node {node}): "
                                                   f"{error_names(error, sep='|')} needs a look (only a watchdog "
                                                   "expiry is re-armed); once someone clears it (Clear_Errors) the "
                                                   "bridge re-arms"))
                continue
            if now - self.rearm_since > self.cfg.bridge.startup_timeout:
                self.gave_up.add(side)
                notes.append(self._note("error", "", f"{JOINTS[side]} (node {node}) did not re-arm within "
                                               f"bridge.startup_timeout = {self.cfg.bridge.startup_timeout:g} s: "
                                               "giving up; restart the bridge"))
                continue
            notes.append(self._note("info", "rearms", f"re-arming {JOINTS[side]} (node {node}): "
                                                f"{state_name(self.axis_state[side])}, {error_names(error, sep='|')}"))
            out += self.arm_frames(side)
        if waiting and not out:  # an estop waits for a person: bridge.startup_timeout runs from when it is cleared
            self.rearm_since = None
        return out, notes

    # ---- link health ---------------------------------------------------------------------------------------------
    def link_error(self, what: str, now: float, wall: float) -> list[Note]:
        """A send or receive failed: a Note only when this starts a bus fault."""
        return self._link(self.health.error(now, what, wall), now)

    def _link(self, change: Change | None, now: float) -> list[Note]:
        if change is None:
            return []
        can_cfg = self.cfg.can
        if change.fault:
            return [self._note("error", "bus_faults",
                         f"CAN bus fault on {can_cfg.interface}/{can_cfg.channel}: {change.reason}. Wheel commands are "
                         "not reaching the motors; retrying (the controllers' watchdogs stop the wheels)")]
        self.next_rearm = -math.inf
        self.rearm_since = None
        self.gave_up.clear()
        return [self._note("warning", "", f"CAN bus {can_cfg.interface}/{can_cfg.channel} back after "
                                    f"{change.duration:.2f} s ({change.reason}); re-arming the axes if needed")]

    def status(self) -> tuple[str, str]:
        """("ok" | "warn" | "error", message) of the bridge."""
        if self.health.reason is not None:
            return "error", f"CAN bus fault: {self.health.reason}"
        if self.stall is not None:
            return "error", f"stalled, both wheels held at zero: {self.stall}"
        return "ok", "running"

    # ---- frames --------------------------------------------------------------------------------------------------
    def on_frames(self, frames: list[Any], wall: float, now: float) -> Decoded:
        """A batch of frames received together (python-can Messages, in arrival order), at wall-clock `wall` and
        monotonic `now`: decoded, or shed to the newest of each id when the first is older than max_frame_lag."""
        out = Decoded([], [], [], [], 0, [])
        max_lag = self.cfg.bridge.max_frame_lag
        behind = lag(frames[0].timestamp, wall) if max_lag > 0 and frames else None
        decode = frames
        if behind is not None and behind > max_lag:
            decode, shed = newest_per_id(frames)
            if shed:
                out = out._replace(shed=shed)
                self._count("shed_frames", shed)
                if self._behind is None:
                    out.notes.append(self._note("warning", "", f"bridge is {behind:.2f} s behind the bus "
                                                         f"(bridge.max_frame_lag = {max_lag:g} s): decoding only the "
                                                         "newest frame of each id until it catches up; superseded "
                                                         "frames are not on can/rx"))
                    self._behind = (now, now, shed)
                else:
                    self._behind = (self._behind[0], now, self._behind[2] + shed)
        else:
            self.caught_up(now, out.notes)
        for f in frames:
            self._count("rx_frames")
            if not f.is_error_frame:  # an error frame proves a faulty bus, not a working one
                out.notes.extend(self._link(self.health.frame(now, f.timestamp or None), now))
        for f in decode:
            out.mirrored.append(f)
            self._decode(f, out)
        self._update_stall(out.notes)
        return out

    def caught_up(self, now: float, notes: list[Note]) -> None:
        """A batch arrived in time: after CAUGHT_UP_AFTER of that, the episode of being behind is over (logged)."""
        if self._behind is not None and now - self._behind[1] > CAUGHT_UP_AFTER:
            since, last, shed = self._behind
            notes.append(self._note("info", "", f"bridge caught up with the bus: {shed} superseded frames shed over "
                                          f"{last - since:.1f} s"))
            self._behind = None

    def _decode(self, f: Any, out: Decoded) -> None:
        if f.is_error_frame or f.is_remote_frame:
            self._count("error_frames" if f.is_error_frame else "rtr_frames")  # mirrored, never decoded
            return
        if f.is_extended_id or protocol.split_id(f.arbitration_id)[0] not in self.nodes:
            self._count("other_frames")  # another device's traffic on a shared bus: mirrored, not ours to decode
            return
        try:
            decoded = protocol.decode(f.arbitration_id, bytes(f.data))
        except ProtocolError as exc:
            out.notes.append(self._note("error", "bad_frame", f"ignoring frame 0x{f.arbitration_id:03X}: {exc}"))
            return
        side = self.nodes.index(decoded.node_id)
        s, stamp = decoded.signals, f.timestamp
        if decoded.cmd == Cmd.HEARTBEAT:
            self._heartbeat(side, stamp, int(s["Axis_Error"]), int(s["Axis_State"]), s, out)
        elif decoded.cmd == Cmd.GET_ENCODER_ESTIMATES:
            pos, vel = float(s["Pos_Estimate"]), float(s["Vel_Estimate"])
            if not (math.isfinite(pos) and math.isfinite(vel)):
                out.notes.append(self._note("error", "bad_frame",
                                      f"node {decoded.node_id} sent non-finite encoder estimates {pos}, {vel}"))
                return
            pair = self.estimates.add(side, stamp, (pos, vel))
            if pair is not None:
                u = self.units
                out.states.append(WheelState(pair.stamp,
                                             (u[LEFT].wheel_rad(pair.left[0]), u[RIGHT].wheel_rad(pair.right[0])),
                                             (u[LEFT].wheel_rad(pair.left[1]), u[RIGHT].wheel_rad(pair.right[1]))))
        elif decoded.cmd == Cmd.GET_ENCODER_COUNT:
            raw, in_cpr = int(s["Shadow_Count"]), int(s["Count_In_CPR"])
            count, jump = self.count_guards[side].update(stamp, raw)
            if jump is not None:
                out.notes.append(self._note("error", "count_jumps", f"{JOINTS[side]} (node {decoded.node_id}) encoder "
                                            f"count jumped by {jump} counts in one frame, faster than the wheel can "
                                            "turn (a controller reboot restarts it at 0): re-based, so odometry "
                                            "does not jump"))
            if count != raw:  # re-based once: Count_In_CPR follows the published count
                in_cpr = count % self.cfg.robot.encoder_cpr
            pair = self.counts.add(side, stamp, (count, in_cpr))
            if pair is not None:
                out.ticks.append(Ticks(pair.stamp, (pair.left[0], pair.right[0]), (pair.left[1], pair.right[1])))

    def _heartbeat(self, side: int, stamp: float, axis_error: int, axis_state: int, s: dict[str, Any],
                   out: Decoded) -> None:
        changed = (axis_error, axis_state) != (self.axis_error[side], self.axis_state[side])
        self.axis_error[side], self.axis_state[side] = axis_error, axis_state
        self.heartbeat_seen = True
        if changed and axis_error:
            out.notes.append(self._note("error", "axis_faults", f"{JOINTS[side]} (node {self.nodes[side]}) reports "
                                                          f"{error_names(axis_error, sep='|')}, state "
                                                          f"{state_name(axis_state)}"))
        out.statuses.append(AxisStatus(side, stamp, axis_error, axis_state,
                                       {"motor_error_flag": int(s["Motor_Error_Flag"]),
                                        "encoder_error_flag": int(s["Encoder_Error_Flag"]),
                                        "controller_error_flag": int(s["Controller_Error_Flag"])}))
