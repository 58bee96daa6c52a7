"""The two-axis ODrive controller as a pure object: CAN frames in, CAN frames out, physics advanced in fixed steps.

Owns one `Drive` per wheel (axis + motor + encoder), the vehicle plant (11.14), the cyclic transmit schedules and the
counters; frames go through trundle.odrive.protocol (the DBC), and the caller passes sim time `now` and the step dt.
Details: docs/emulator.md#firmware
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from firmware_emu.axis import Axis, Event
from firmware_emu.encoder import Encoder
from firmware_emu.motor import Motor, MotorParams
from firmware_emu.plant import Plant
from trundle.config import Config
from trundle.odrive import protocol
from trundle.odrive.protocol import Cmd

TAU = 2.0 * math.pi
GRID_EPS = 1e-9  # [s] tolerance of the sim-time grid comparison (float rounding of k * dt)
MAX_PENDING_EVENTS = 1000
MAX_CACHED_HEARTBEATS = 256  # distinct (node, error, state) heartbeats kept encoded
RTR_ANSWERABLE = frozenset({Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_ENCODER_COUNT,
                            Cmd.GET_BUS_VOLTAGE_CURRENT})
CONTROLLER_TO_HOST = frozenset({Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_ENCODER_COUNT,
                                Cmd.GET_BUS_VOLTAGE_CURRENT})
COUNTERS = ("rx_frames", "tx_frames", "bad_frames", "unexpected_frames", "ignored_other_node", "ignored_extended",
            "rejected_input_vel", "rejected_controller_mode", "rejected_axis_state", "rejected_limits", "estop",
            "watchdog_expired", "reboots", "encode_errors", "events_dropped")


class Frame(NamedTuple):
    arbitration_id: int
    data: bytes


class GridSchedule:
    """Fires once per grid point k * period (k = 1, 2, ...) of sim time; skipped points are not replayed."""

    __slots__ = ("_next", "period")

    def __init__(self, period: float) -> None:
        if not period > 0:
            raise ValueError(f"schedule period must be > 0 s, got {period}")
        self.period = period
        self._next = 1  # index of the next grid point

    def due(self, now: float) -> bool:
        if now + GRID_EPS < self._next * self.period:
            return False
        self._next = math.floor((now + GRID_EPS) / self.period) + 1
        return True

    @property
    def next_time(self) -> float:
        """Sim time [s] of the next grid point that will fire."""
        return self._next * self.period


class Drive:
    """One wheel: its CAN node's axis, the motor and the encoder."""

    __slots__ = ("axis", "encoder", "motor", "name", "node_id")

    def __init__(self, name: str, node_id: int, cfg: Config, params: MotorParams) -> None:
        self.name = name
        self.node_id = node_id
        self.axis = Axis(node_id, cfg.emulator, cfg.odrive.watchdog_timeout)
        self.motor = Motor(params)
        self.encoder = Encoder(cfg.robot.encoder_cpr, cfg.emulator.encoder_bandwidth)


class Firmware:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        params = MotorParams.from_config(cfg)
        self.left = Drive("left", cfg.robot.left.node_id, cfg, params)
        self.right = Drive("right", cfg.robot.right.node_id, cfg, params)
        self.drives: dict[int, Drive] = {d.node_id: d for d in (self.left, self.right)}
        self.plant = Plant.from_config(cfg)
        self.bus_voltage = cfg.emulator.bus_voltage
        self._heartbeat = GridSchedule(cfg.odrive.heartbeat_period)
        self._encoder = GridSchedule(cfg.odrive.encoder_period)
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.now = 0.0  # sim time of the last step [s]
        self.steps = 0
        self._events: list[Event] = []
        self._heartbeats: dict[tuple[int, int, int], tuple[int, bytes]] = {}
        estimates, counts = protocol.layout(Cmd.GET_ENCODER_ESTIMATES), protocol.layout(Cmd.GET_ENCODER_COUNT)
        if estimates is None or counts is None or estimates.names != ("Pos_Estimate", "Vel_Estimate") or \
                counts.names != ("Shadow_Count", "Count_In_CPR"):
            raise RuntimeError("the DBC's encoder messages are not the ones this emulator packs: fix the DBC")
        self._estimates, self._counts = estimates.codec, counts.codec
        self._counts_fit = counts.int_ranges[0] == (-(1 << 31), (1 << 31) - 1) and \
            counts.int_ranges[1][0] <= 0 and counts.int_ranges[1][1] >= cfg.robot.encoder_cpr - 1

    # ---- input ------------------------------------------------------------------------------------------------------

    def handle_frame(self, arbitration_id: int, data: bytes, is_rtr: bool, now: float,
                     is_extended: bool = False) -> list[Frame]:
        """Process one received frame at sim time `now`; returns the immediate replies (RTR answers)."""
        self._count("rx_frames")
        if is_extended or arbitration_id > 0x7FF:
            self._count("ignored_extended")
            return []
        node_id, _cmd = protocol.split_id(arbitration_id)
        drive = self.drives.get(node_id)
        if drive is None:
            self._count("ignored_other_node")
            return []
        try:
            msg = protocol.decode(arbitration_id, bytes(data), is_rtr=is_rtr)
        except protocol.ProtocolError as exc:
            self._report("bad_frames", node_id, f"bad frame 0x{arbitration_id:03X} [{bytes(data).hex()}]: {exc}")
            return []
        if msg.is_rtr:
            if msg.cmd in RTR_ANSWERABLE:
                return self._frames([self._encode_get(drive, msg.cmd)])
            self._report("bad_frames", node_id, f"RTR for {msg.cmd.name} cannot be answered")
            return []
        self._dispatch(drive, msg, now)
        self._collect(drive)
        return []

    def _dispatch(self, drive: Drive, msg: protocol.Decoded, now: float) -> None:
        axis, s = drive.axis, msg.signals
        if msg.cmd == Cmd.SET_INPUT_VEL:
            axis.set_input_vel(float(s["Input_Vel"]), float(s["Input_Torque_FF"]), now)
        elif msg.cmd == Cmd.SET_AXIS_STATE:
            axis.request_state(int(s["Axis_Requested_State"]), now)
        elif msg.cmd == Cmd.SET_CONTROLLER_MODE:
            axis.set_controller_mode(int(s["Control_Mode"]), int(s["Input_Mode"]))
        elif msg.cmd == Cmd.SET_LIMITS:
            axis.set_limits(float(s["Velocity_Limit"]), float(s["Current_Limit"]))
        elif msg.cmd == Cmd.ESTOP:
            axis.estop()
        elif msg.cmd == Cmd.CLEAR_ERRORS:
            axis.clear_errors()
        elif msg.cmd == Cmd.REBOOT:
            self.reboot()
        elif msg.cmd in CONTROLLER_TO_HOST:
            self._report("unexpected_frames", drive.node_id,
                         f"{msg.cmd.name} data frame addressed to emulated node {drive.node_id}: another device "
                         "with the same node id on the bus?")

    def reboot(self) -> None:
        """Board reboot: both axes to power-on state, encoder counts restart at 0 (the wheels keep their momentum)."""
        for drive in self.drives.values():
            drive.axis.power_on()
            drive.encoder.power_on(drive.motor.angle)
        self._report("reboots", -1, "Reboot: both axes back to power-on state (IDLE, no errors, counts at 0)",
                     level="info")

    # ---- one fixed step -------------------------------------------------------------------------------------------

    def step(self, dt: float, now: float) -> list[Frame]:
        """Advance physics by dt to sim time `now` and return the cyclic frames due at `now`."""
        self._physics(dt, now)
        heartbeat, encoder = self._heartbeat.due(now), self._encoder.due(now)
        if not (heartbeat or encoder):
            return []
        out: list[tuple[int, bytes] | None] = []
        for drive in self.drives.values():
            if heartbeat:
                out.append(self._heartbeat_frame(drive))
            if encoder:
                out.extend(self._encoder_frames(drive))
        return self._frames(out)

    def integrate(self, dt: float, first: int, n: int) -> None:
        """Advance the physics n steps, to sim times k dt for k = first + 1 .. first + n, with no cyclic output due
        in them (the caller stops short of `next_output_time`): `step` without its schedules."""
        physics = self._physics
        for k in range(first + 1, first + n + 1):
            physics(dt, k * dt)

    def _physics(self, dt: float, now: float) -> None:
        """One step of both drives (axis -> current, motor -> shaft angle, encoder) and the plant; 1,000 a second."""
        self.now = now
        self.steps += 1
        left, right = self.left, self.right
        la, lm, le = left.axis, left.motor, left.encoder
        ra, rm, re = right.axis, right.motor, right.encoder
        dl = lm.step(la.update(now, dt, le.vel_estimate, lm.params.torque_constant), dt)
        le.update(lm.angle, dt)
        dr = rm.step(ra.update(now, dt, re.vel_estimate, rm.params.torque_constant), dt)
        re.update(rm.angle, dt)
        self.plant.advance(dl, dr, lm.omega, rm.omega)
        if la.events or ra.events:  # rare: state changes, a watchdog expiry
            self._collect(left)
            self._collect(right)

    def next_output_time(self) -> float:
        """Sim time [s] of the next cyclic frame (heartbeat or encoder), the instant the shell must be awake for."""
        return min(self._heartbeat.next_time, self._encoder.next_time)

    # ---- output -----------------------------------------------------------------------------------------------------

    def bus_current(self) -> float:
        """I_bus = sum(Kt I omega) / V_bus [A]."""
        power = sum(d.motor.torque * d.motor.omega for d in self.drives.values())
        return power / self.bus_voltage

    def _encode_get(self, drive: Drive, cmd: Cmd) -> tuple[int, bytes] | None:
        node = drive.node_id
        try:
            if cmd == Cmd.HEARTBEAT:
                axis = drive.axis
                return protocol.encode(node, cmd, Axis_Error=int(axis.error), Axis_State=int(axis.state),
                                       Motor_Error_Flag=0, Encoder_Error_Flag=0, Controller_Error_Flag=0,
                                       Trajectory_Done_Flag=1)
            if cmd == Cmd.GET_ENCODER_ESTIMATES:
                return protocol.encode(node, cmd, Pos_Estimate=drive.encoder.pos_estimate,
                                       Vel_Estimate=drive.encoder.vel_estimate)
            if cmd == Cmd.GET_ENCODER_COUNT:
                return protocol.encode(node, cmd, Shadow_Count=drive.encoder.shadow_count,
                                       Count_In_CPR=drive.encoder.count_in_cpr)
            return protocol.encode(node, Cmd.GET_BUS_VOLTAGE_CURRENT, Bus_Voltage=self.bus_voltage,
                                   Bus_Current=self.bus_current())
        except Exception as exc:  # e.g. a float beyond f32 range: report, never crash the firmware
            self._report("encode_errors", node, f"cannot encode {cmd.name}: {exc}")
            return None

    def _heartbeat_frame(self, drive: Drive) -> tuple[int, bytes] | None:
        """The cyclic Heartbeat; it changes only with the axis state and error, so each distinct one is encoded once
        (cantools packs its bit fields at ~10 us a frame)."""
        key = (drive.node_id, int(drive.axis.error), int(drive.axis.state))
        frame = self._heartbeats.get(key)
        if frame is None:
            frame = self._encode_get(drive, Cmd.HEARTBEAT)
            if frame is not None and len(self._heartbeats) < MAX_CACHED_HEARTBEATS:
                self._heartbeats[key] = frame
        return frame

    def _encoder_frames(self, drive: Drive) -> tuple[tuple[int, bytes] | None, tuple[int, bytes] | None]:
        """Get_Encoder_Estimates and Get_Encoder_Count, 200 frames a second each: packed with the DBC's compiled
        layouts (protocol.layout) when every value is one the layout holds, else through protocol.encode."""
        enc, node = drive.encoder, drive.node_id
        pos, vel = enc.pos_estimate, enc.vel_estimate
        if abs(pos) <= protocol.F32_PACKABLE and abs(vel) <= protocol.F32_PACKABLE:  # False for NaN and inf
            estimates: tuple[int, bytes] | None = (protocol.arbitration_id(node, Cmd.GET_ENCODER_ESTIMATES),
                                                   self._estimates.pack(pos, vel))
        else:
            estimates = self._encode_get(drive, Cmd.GET_ENCODER_ESTIMATES)
        # Shadow_Count is an int32 (wrapped) and Count_In_CPR is in [0, CPR): the layout holds them when CPR does
        count = (protocol.arbitration_id(node, Cmd.GET_ENCODER_COUNT),
                 self._counts.pack(enc.shadow_count, enc.count_in_cpr)) if self._counts_fit else \
            self._encode_get(drive, Cmd.GET_ENCODER_COUNT)
        return estimates, count

    def _frames(self, encoded: list[tuple[int, bytes] | None]) -> list[Frame]:
        frames = [Frame(arb, data) for arb, data in (e for e in encoded if e is not None)]
        self.counters["tx_frames"] += len(frames)
        return frames

    # ---- counters and events ------------------------------------------------------------------------------------

    def _count(self, kind: str, n: int = 1) -> None:
        self.counters[kind] = self.counters.get(kind, 0) + n

    def _push(self, event: Event) -> None:
        self._count(event.kind)
        if len(self._events) >= MAX_PENDING_EVENTS:
            self._count("events_dropped")
            return
        self._events.append(event)

    def _report(self, kind: str, node_id: int, message: str, level: str = "warning") -> None:
        self._push(Event(level, kind, node_id, message))

    def _collect(self, drive: Drive) -> None:
        if drive.axis.events:
            for event in drive.axis.events:
                self._push(event)
            drive.axis.events.clear()

    def drain_events(self) -> list[Event]:
        """The events since the last call (rejections, state changes, bad frames), oldest first."""
        events, self._events = self._events, []
        return events

    def status(self) -> dict[str, Any]:
        """Counters and per-axis state, flat, for diagnostics."""
        values: dict[str, Any] = dict(self.counters)
        values["sim_time"] = round(self.now, 6)
        for drive in (self.left, self.right):
            a, e = drive.axis, drive.encoder
            values[f"{drive.name}.node_id"] = drive.node_id
            values[f"{drive.name}.state"] = a.state.name
            values[f"{drive.name}.axis_error"] = f"0x{int(a.error):X}"
            values[f"{drive.name}.input_vel"] = round(a.input_vel, 4)
            values[f"{drive.name}.vel_estimate"] = round(e.vel_estimate, 4)
            values[f"{drive.name}.shadow_count"] = e.shadow_count
        pose = self.plant.pose
        values["ground_truth"] = f"{pose.x:.3f} {pose.y:.3f} {pose.theta:.3f}"
        return values
