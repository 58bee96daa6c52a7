"""Bridge process: ODrive CAN Simple on the CAN bus <-> ROS 2 messages on Zenoh.

From the bus: per-wheel JointState (rad, rad/s) from Get_Encoder_Estimates, raw WheelTicks from Get_Encoder_Count,
motor status (DiagnosticArray) from each Heartbeat, and every raw frame (can/rx). To the bus: Set_Input_Vel at a fixed
rate from the latest `wheels/cmd` (zeros once it is older than bridge.command_timeout), every frame also on can/tx.
On start it brings both axes to velocity control and CLOSED_LOOP_CONTROL and exits non-zero, naming the axis and its
errors, if they do not come up. On stop it commands zero and puts both axes in IDLE.

A bus fault (the interface going down, failed sends or receives, or silence for bridge.bus_silence_timeout;
`bridge.bus_health`) is logged once, counted (`bus_faults`) and reported at once on the bridge's diagnostics (level
ERROR, "CAN bus fault: ..."); the bridge keeps running and retrying. When frames arrive again it says so and re-arms
the axes whose only error is the watchdog expiry the outage caused (ODrive stops a motor whose commands stop); an
axis with any other error stays disarmed, and the error is logged. With bridge.can_log set, every raw frame is also
written in a CAN tools' format (candump .log, .asc, .blf; `bridge.frame_log`).

A bridge that has fallen behind the bus (a received frame older than bridge.max_frame_lag: an overloaded computer)
drains the queue and decodes only the newest frame of each id (`bridge.backlog`): the superseded ones are counted
(`shed_frames`), written to the CAN log, not decoded and not published on can/rx. Falling behind and catching up are
logged once each.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import can

from bridge.backlog import lag, newest_per_id
from bridge.bus_health import BusHealth, Change
from bridge.frame_log import FrameLog
from bridge.wheel_state import LEFT, RIGHT, AxisUnits, WheelPairer
from trundle import msgs, topics
from trundle.canbus import open_bus
from trundle.component import Component, add_can_args, run_main
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import AxisError, AxisState, Cmd, ControlMode, InputMode, ProtocolError

log = logging.getLogger("bridge")

DRAIN_LIMIT = 10_000  # frames taken off the bus at once when behind (over 20 s of both axes at the default rates)
CAUGHT_UP_AFTER = 5.0  # [s] of frames in time before falling behind again counts as a new episode


def describe_errors(axis_error: int) -> str:
    if axis_error == 0:
        return "no error"
    names = [flag.name for flag in AxisError if flag and axis_error & flag and flag.name]
    rest = axis_error & ~sum(int(f) for f in AxisError)
    if rest:
        names.append(f"0x{rest:X}")
    return "|".join(names)


def axis_state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"state {state}"


class Bridge:
    def __init__(self, cfg: Config, comp: Component, bus: can.BusABC, frame_log: FrameLog | None = None) -> None:
        self.cfg = cfg
        self.frame_log = frame_log
        self.comp = comp
        self.bus = bus
        robot = cfg.robot
        self.nodes = (robot.left.node_id, robot.right.node_id)
        self.units = (AxisUnits(robot.gear_ratio, robot.left.direction),
                      AxisUnits(robot.gear_ratio, robot.right.direction))
        window = cfg.bridge.pair_window
        self.estimates: WheelPairer[tuple[float, float]] = WheelPairer(window)
        self.counts: WheelPairer[tuple[int, int]] = WheelPairer(window)
        self.axis_state = [AxisState.UNDEFINED, AxisState.UNDEFINED]
        self.axis_error = [0, 0]
        self._send_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._cmd: tuple[float, float, float] | None = None  # (left rad/s, right rad/s, monotonic receive time)
        self.pub_state = comp.publisher(topics.WHEEL_STATE)
        self.pub_ticks = comp.publisher(topics.WHEEL_TICKS)
        self.pub_status = comp.publisher(topics.MOTOR_STATUS)
        self.pub_rx = comp.publisher(topics.CAN_RX)
        self.pub_tx = comp.publisher(topics.CAN_TX)
        self.heartbeat_seen = threading.Event()
        self.health = BusHealth(cfg.bridge.bus_silence_timeout)
        self._health_lock = threading.Lock()
        self.report_now = threading.Event()  # the main loop publishes diagnostics at once when set
        self.rearm_until = 0.0  # monotonic deadline for re-arming axes after a bus fault
        self._next_rearm = 0.0
        self._refused_rearm: set[int] = set()
        self._behind: tuple[float, float, int] | None = None  # (since, last seen behind [monotonic], frames shed)

    # ---- link health ---------------------------------------------------------------------------------------------
    def link(self, event: str, detail: str = "", stamp: float | None = None) -> None:
        """Feed the health monitor: event is "error" (detail says what failed), "frame" (sent at `stamp`, wall
        time) or "check"."""
        now, wall = time.monotonic(), time.time()
        with self._health_lock:
            change = (self.health.error(now, detail, wall) if event == "error" else
                      self.health.frame(now, stamp) if event == "frame" else self.health.check(now, wall))
        if change is not None:
            self.on_link_change(change, now)

    def on_link_change(self, change: Change, now: float) -> None:
        can_cfg = self.cfg.can
        if change.fault:
            self.comp.counters.inc("bus_faults")
            log.error("CAN bus fault on %s/%s: %s. Wheel commands are not reaching the motors; retrying (the "
                      "controllers' watchdogs stop the wheels)", can_cfg.interface, can_cfg.channel, change.reason)
        else:
            log.warning("CAN bus %s/%s back after %.2f s (%s); re-arming the axes if needed", can_cfg.interface,
                        can_cfg.channel, change.duration, change.reason)
            self.rearm_until = now + self.cfg.bridge.startup_timeout
            self._refused_rearm.clear()
        self.report_now.set()

    def status(self) -> tuple[int, str]:
        """(diagnostic level, message) of the bridge."""
        with self._health_lock:
            reason = self.health.reason
        return (msgs.ERROR, f"CAN bus fault: {reason}") if reason is not None else (msgs.OK, "running")

    def rearm(self) -> None:
        """After a bus fault: bring axes back to CLOSED_LOOP_CONTROL if the outage's watchdog expiry is all that
        stopped them (re-sent every 0.5 s until bridge.startup_timeout after the recovery)."""
        now = time.monotonic()
        if now >= self.rearm_until or now < self._next_rearm or self.health.faulted:
            return
        self._next_rearm = now + 0.5
        mode = InputMode[self.cfg.bridge.input_mode]
        for side in (LEFT, RIGHT):
            if self.axis_state[side] == AxisState.CLOSED_LOOP_CONTROL:
                continue
            node, error = self.nodes[side], self.axis_error[side]
            if error & ~int(AxisError.WATCHDOG_TIMER_EXPIRED):
                if side not in self._refused_rearm:
                    self._refused_rearm.add(side)
                    log.error("not re-arming %s (node %d) after the bus fault: %s", topics.WHEEL_JOINTS[side], node,
                              describe_errors(error))
                continue
            log.info("re-arming %s (node %d): %s, %s", topics.WHEEL_JOINTS[side], node,
                     axis_state_name(self.axis_state[side]), describe_errors(error))
            self.send(node, Cmd.CLEAR_ERRORS)
            self.send(node, Cmd.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.VELOCITY_CONTROL),
                      Input_Mode=int(mode))
            self.send(node, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL))

    # ---- to the bus ----------------------------------------------------------------------------------------------
    def send(self, node_id: int, cmd: Cmd, **signals: Any) -> None:
        arb_id, data = protocol.encode(node_id, cmd, **signals)
        message = can.Message(arbitration_id=arb_id, data=data, is_extended_id=False)
        try:
            with self._send_lock:
                self.bus.send(message, timeout=0.01)
        except can.CanError as exc:
            self.comp.counters.inc("send_error")
            self.link("error", f"send of {cmd.name} to node {node_id} failed: {exc}")  # logged once per fault
            return
        self.comp.counters.inc("tx_frames")
        message.timestamp = time.time()
        self.pub_tx.put(msgs.can_frame(message.timestamp, arb_id, data))
        if self.frame_log is not None:
            self.frame_log.write(message, rx=False)

    def enable(self) -> None:
        mode = InputMode[self.cfg.bridge.input_mode]
        for node in self.nodes:
            self.send(node, Cmd.CLEAR_ERRORS)
            self.send(node, Cmd.SET_CONTROLLER_MODE,
                      Control_Mode=int(ControlMode.VELOCITY_CONTROL), Input_Mode=int(mode))
            self.send(node, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL))

    def disable(self) -> None:
        for node in self.nodes:
            self.send(node, Cmd.SET_INPUT_VEL, Input_Vel=0.0, Input_Torque_FF=0.0)
            self.send(node, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.IDLE))

    def on_wheel_cmd(self, msg: Any) -> None:
        names = list(msg.name)
        try:
            idx = [names.index(n) for n in topics.WHEEL_JOINTS]
            speeds = [float(msg.velocity[i]) for i in idx]
        except (ValueError, IndexError):
            self.comp.counters.inc("bad_command")
            log.error("wheel command without velocities for %s/%s: names %s", *topics.WHEEL_JOINTS, names)
            return
        if not all(math.isfinite(s) for s in speeds):
            self.comp.counters.inc("bad_command")
            log.error("rejecting non-finite wheel command %s", speeds)
            return
        limit = self.cfg.robot.max_wheel_speed
        if any(abs(s) > limit * (1 + 1e-9) for s in speeds):  # not for the last-bit rounding of a saturated command
            self.comp.counters.inc("clamped_command")
            log.warning("wheel command %s exceeds robot.max_wheel_speed=%.3f rad/s: clamped", speeds, limit)
            speeds = [max(-limit, min(limit, s)) for s in speeds]
        with self._cmd_lock:
            self._cmd = (speeds[0], speeds[1], time.monotonic())

    def command_tick(self) -> None:
        with self._cmd_lock:
            cmd = self._cmd
        if cmd is None or time.monotonic() - cmd[2] > self.cfg.bridge.command_timeout:
            speeds = (0.0, 0.0)
            if cmd is not None:
                self.comp.counters.inc("stale_command_ticks")
        else:
            speeds = (cmd[0], cmd[1])
        for side in (LEFT, RIGHT):
            turns_s = self.units[side].motor_turns(speeds[side])
            self.send(self.nodes[side], Cmd.SET_INPUT_VEL, Input_Vel=turns_s, Input_Torque_FF=0.0)

    # ---- from the bus --------------------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.05) -> int:
        """Receive and handle what the bus has: one frame, or all that is queued when that frame shows the bridge is
        behind (then only the newest of each id is decoded). Returns the number of frames received."""
        frame = self.bus.recv(timeout=timeout)
        if frame is None:
            return 0
        max_lag = self.cfg.bridge.max_frame_lag
        behind = lag(frame.timestamp, time.time()) if max_lag > 0 else None
        if behind is None or behind <= max_lag:
            self.caught_up(time.monotonic())
            self.handle(frame)
            return 1
        batch = [frame]
        try:
            while len(batch) < DRAIN_LIMIT:
                more = self.bus.recv(timeout=0.0)
                if more is None:
                    break
                batch.append(more)
        finally:  # a receive failing mid-drain still leaves the frames drained so far to handle
            self.on_backlog(batch, behind, time.monotonic())
        return len(batch)

    def on_backlog(self, frames: list[can.Message], behind: float, now: float) -> None:
        """A batch drained while `behind` [s]: decode the newest frame of each id, only note the superseded ones."""
        kept, shed = newest_per_id(frames)
        if shed:
            self.comp.counters.inc("shed_frames", shed)
            if self._behind is None:
                log.warning("bridge is %.2f s behind the bus (bridge.max_frame_lag = %g s): decoding only the newest "
                            "frame of each id until it catches up; superseded frames are not on can/rx",
                            behind, self.cfg.bridge.max_frame_lag)
                self._behind = (now, now, shed)
            else:
                self._behind = (self._behind[0], now, self._behind[2] + shed)
        decode = {id(f) for f in kept}
        for f in frames:
            if id(f) in decode:
                self.handle(f)
            else:
                self.note(f)

    def caught_up(self, now: float) -> None:
        """A frame arrived in time: after CAUGHT_UP_AFTER of that, the episode of being behind is over (logged)."""
        if self._behind is not None and now - self._behind[1] > CAUGHT_UP_AFTER:
            since, last, shed = self._behind
            log.info("bridge caught up with the bus: %d superseded frames shed over %.1f s", shed, last - since)
            self._behind = None

    def handle(self, frame: can.Message) -> None:
        try:
            self.on_frame(frame)
        except Exception:  # one bad frame must not stop the bridge
            self.comp.counters.inc("frame_handler_error")
            log.exception("handling frame %s failed", frame)

    def note(self, frame: can.Message) -> None:
        """What every received frame gets: counted, proof of a live link, and in the CAN log."""
        self.comp.counters.inc("rx_frames")
        if not frame.is_error_frame:  # an error frame proves a faulty bus, not a working one
            self.link("frame", stamp=frame.timestamp or None)
        if self.frame_log is not None:
            self.frame_log.write(frame, rx=True)

    def on_frame(self, frame: can.Message) -> None:
        stamp = frame.timestamp or time.time()
        self.note(frame)
        self.pub_rx.put(msgs.can_frame(stamp, frame.arbitration_id, bytes(frame.data), frame.is_remote_frame,
                                       frame.is_extended_id, frame.is_error_frame, frame.dlc))
        if frame.is_error_frame or frame.is_remote_frame:
            return
        try:
            decoded = protocol.decode(frame.arbitration_id, bytes(frame.data), is_extended=frame.is_extended_id)
        except ProtocolError as exc:
            self.comp.counters.inc("bad_frame")
            log.error("ignoring frame 0x%03X: %s", frame.arbitration_id, exc)
            return
        if decoded.node_id not in self.nodes:
            return
        side = self.nodes.index(decoded.node_id)
        s = decoded.signals
        if decoded.cmd == Cmd.HEARTBEAT:
            self.on_heartbeat(side, stamp, int(s["Axis_Error"]), int(s["Axis_State"]), s)
        elif decoded.cmd == Cmd.GET_ENCODER_ESTIMATES:
            pos, vel = float(s["Pos_Estimate"]), float(s["Vel_Estimate"])
            if not (math.isfinite(pos) and math.isfinite(vel)):
                self.comp.counters.inc("bad_frame")
                log.error("node %d sent non-finite encoder estimates %s, %s", decoded.node_id, pos, vel)
                return
            pair = self.estimates.add(side, stamp, (pos, vel))
            if pair is not None:
                u = self.units
                self.pub_state.put(msgs.joint_state(
                    pair.stamp, list(topics.WHEEL_JOINTS),
                    position=[u[LEFT].wheel_rad(pair.left[0]), u[RIGHT].wheel_rad(pair.right[0])],
                    velocity=[u[LEFT].wheel_rad(pair.left[1]), u[RIGHT].wheel_rad(pair.right[1])],
                ))
        elif decoded.cmd == Cmd.GET_ENCODER_COUNT:
            pair = self.counts.add(side, stamp, (int(s["Shadow_Count"]), int(s["Count_In_CPR"])))
            if pair is not None:
                cpt = self.cfg.robot.counts_per_wheel_turn
                self.pub_ticks.put(msgs.wheel_ticks(pair.stamp, list(topics.WHEEL_JOINTS),
                                                    [pair.left[0], pair.right[0]], [pair.left[1], pair.right[1]],
                                                    [cpt, cpt]))

    def on_heartbeat(self, side: int, stamp: float, axis_error: int, axis_state: int, s: dict[str, Any]) -> None:
        node = self.nodes[side]
        changed = (axis_error, axis_state) != (self.axis_error[side], self.axis_state[side])
        self.axis_error[side], self.axis_state[side] = axis_error, axis_state
        self.heartbeat_seen.set()
        closed = axis_state == AxisState.CLOSED_LOOP_CONTROL
        level = msgs.ERROR if axis_error else (msgs.OK if closed else msgs.WARN)
        state_name = axis_state_name(axis_state)
        if changed and axis_error:
            self.comp.counters.inc("axis_faults")
            log.error("%s (node %d) reports %s, state %s", topics.WHEEL_JOINTS[side], node,
                      describe_errors(axis_error), state_name)
        self.pub_status.put(msgs.diagnostic_array(stamp, [(
            level, topics.WHEEL_JOINTS[side], f"{state_name}, {describe_errors(axis_error)}", f"odrive node {node}",
            {"axis_state": axis_state, "axis_error": f"0x{axis_error:08X}",
             "motor_error_flag": s["Motor_Error_Flag"], "encoder_error_flag": s["Encoder_Error_Flag"],
             "controller_error_flag": s["Controller_Error_Flag"]},
        )]))

    def both_closed_loop(self) -> bool:
        return all(st == AxisState.CLOSED_LOOP_CONTROL for st in self.axis_state)


def run(cfg: Config, _args: argparse.Namespace) -> int:
    frame_log = None
    if cfg.bridge.can_log:
        try:
            frame_log = FrameLog(Path(cfg.bridge.can_log), cfg.can.channel or cfg.can.interface)
        except (ValueError, OSError) as exc:
            log.error("bridge.can_log = %r: %s (use a .log, .asc, .blf, .csv or .trc file)", cfg.bridge.can_log, exc)
            return 2
        log.info("writing every raw frame to %s", cfg.bridge.can_log)
    comp = Component("bridge", cfg)
    try:
        bus = open_bus(cfg.can, cfg.zenoh)
    except can.CanError as exc:
        log.error("%s", exc)
        comp.close()
        if frame_log is not None:
            frame_log.close()
        return 1
    log.info("CAN %s channel %s, axes: left node %d, right node %d", cfg.can.interface, cfg.can.channel,
             cfg.robot.left.node_id, cfg.robot.right.node_id)
    bridge = Bridge(cfg, comp, bus, frame_log)

    def reader() -> None:
        while not comp.stop.is_set():
            try:
                bridge.pump()
            except can.CanError as exc:
                comp.counters.inc("recv_error")
                bridge.link("error", f"receive failed: {exc}")  # logged once per fault
                comp.stop.wait(0.1)  # a downed interface fails every call at once: do not spin

    thread = threading.Thread(target=reader, name="can-reader", daemon=True)
    thread.start()
    comp.subscribe(topics.WHEEL_CMD, bridge.on_wheel_cmd)
    loop = comp.rate(cfg.bridge.command_rate_hz)
    code = 0
    try:
        code = bring_up(bridge, cfg, loop)
        if code == 0:
            comp.ready()
            while not comp.stop.is_set():
                bridge.link("check")
                bridge.rearm()
                bridge.command_tick()
                level, message = bridge.status()
                comp.diagnostics(extra={"left_state": int(bridge.axis_state[LEFT]),
                                        "right_state": int(bridge.axis_state[RIGHT])},
                                 level=level, message=message, force=bridge.report_now.is_set())
                bridge.report_now.clear()
                loop.sleep()
    finally:
        bridge.disable()
        comp.stop.set()
        thread.join(timeout=1.0)
        bus.shutdown()
        if frame_log is not None:
            frame_log.close()
            log.info("%d frames written to %s", frame_log.frames, frame_log.path)
        comp.close()
    return code


def bring_up(bridge: Bridge, cfg: Config, loop: Any) -> int:
    """Enable both axes, keep their watchdogs fed with zeros, and wait for CLOSED_LOOP_CONTROL in the heartbeats."""
    deadline = time.monotonic() + cfg.bridge.startup_timeout
    next_enable = 0.0
    while not bridge.comp.stop.is_set():
        now = time.monotonic()
        if bridge.both_closed_loop():
            log.info("both axes in CLOSED_LOOP_CONTROL")
            return 0
        if now > deadline:
            for side in (LEFT, RIGHT):
                if bridge.axis_state[side] == AxisState.CLOSED_LOOP_CONTROL:
                    continue
                log.error("%s (node %d) did not reach CLOSED_LOOP_CONTROL: %s, %s", topics.WHEEL_JOINTS[side],
                          bridge.nodes[side], axis_state_name(bridge.axis_state[side]),
                          describe_errors(bridge.axis_error[side]))
            if not bridge.heartbeat_seen.is_set():
                log.error("no heartbeat at all on %s/%s: is the controller powered and the bus configured "
                          "(can.interface, can.channel, robot.*.node_id)?", cfg.can.interface, cfg.can.channel)
            return 1
        if now >= next_enable:  # re-send: the first frames may precede the controller's bus subscription
            bridge.enable()
            next_enable = now + 0.5
        bridge.command_tick()
        loop.sleep()
    return 1


def main(argv: list[str] | None = None) -> int:
    return run_main("bridge", run, argv, __doc__ or "", extra_args=add_can_args)
