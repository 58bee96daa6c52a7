"""The ODrive axis state machine and velocity controller of one CAN node (pure, deterministic, sim time passed in).

Owns axis state (IDLE 1 / CLOSED_LOOP_CONTROL 8), axis_error, control and input mode, input_vel [motor turns/s], the
velocity setpoint, the limits, the watchdog and the velocity PI integrator; bad commands are refused visibly, counted.
Details: docs/emulator.md#axis
"""

from __future__ import annotations

import math
from typing import NamedTuple

from firmware_emu.motor import VelocityPI, clamp
from firmware_emu.watchdog import Watchdog
from trundle.config import EmulatorConfig, OdriveConfig
from trundle.odrive.protocol import AxisError, AxisState, ControlMode, InputMode

TAU = 2.0 * math.pi
MAX_ABS_INPUT_VEL = 1000.0  # [motor turns/s]; beyond this a command is garbage, not a request
MAX_ABS_TORQUE_FF = 100.0  # [Nm]
SUPPORTED_INPUT_MODES = (InputMode.PASSTHROUGH, InputMode.VEL_RAMP)
CLOSED = AxisState.CLOSED_LOOP_CONTROL


class Event(NamedTuple):
    """Something log-worthy that happened on an axis; `kind` doubles as the counter name."""

    level: str  # "info" or "warning"
    kind: str
    node_id: int
    message: str


class Axis:
    def __init__(self, node_id: int, cfg: EmulatorConfig,
                 watchdog_timeout: float = OdriveConfig.watchdog_timeout) -> None:
        self.node_id = node_id
        self.cfg = cfg
        self.pi = VelocityPI(cfg.vel_gain, cfg.vel_integrator_gain)
        self.watchdog = Watchdog(watchdog_timeout, enabled=cfg.enable_watchdog)
        self.events: list[Event] = []
        self.power_on()
        if not cfg.enable_watchdog:
            self._event("warning", "watchdog_disabled", "watchdog disabled (emulator.enable_watchdog = false): "
                        "the axis never idles by itself when commands stop")

    def power_on(self) -> None:
        """The state after power-up or Reboot."""
        self.state = AxisState.IDLE
        self.error = AxisError.NONE
        self.control_mode = ControlMode.VELOCITY_CONTROL
        self.input_mode = InputMode.PASSTHROUGH
        self.input_vel = 0.0  # [motor turns/s]
        self.torque_ff = 0.0  # [Nm]
        self.vel_setpoint = 0.0  # [motor turns/s]
        self.vel_limit = self.cfg.vel_limit_turns_s  # [motor turns/s]
        self.current_limit = self.cfg.current_limit  # [A]
        self.vel_ramp_rate = self.cfg.vel_ramp_rate_turns_s2  # [motor turns/s^2]
        self.current = 0.0  # last commanded current [A]
        self.pi.reset()
        self.watchdog.disarm()

    # ---- helpers ------------------------------------------------------------------------------------------------

    def _event(self, level: str, kind: str, message: str) -> None:
        self.events.append(Event(level, kind, self.node_id, f"node {self.node_id}: {message}"))

    def _go_idle(self) -> None:
        self.state = AxisState.IDLE
        self.input_vel = 0.0
        self.torque_ff = 0.0
        self.vel_setpoint = 0.0
        self.current = 0.0
        self.pi.reset()

    def _fail(self, flag: AxisError, kind: str, message: str) -> None:
        was = self.state
        self.error |= flag
        self._go_idle()
        self._event("warning", kind, f"{message}; axis_error=0x{int(self.error):X}, {was.name} -> IDLE")

    @property
    def closed_loop(self) -> bool:
        return self.state == AxisState.CLOSED_LOOP_CONTROL

    # ---- commands (one per CAN message); each returns True if accepted ----------------------------------------

    def request_state(self, requested: int, now: float) -> bool:
        if requested == AxisState.UNDEFINED:
            return True
        if requested == AxisState.IDLE:
            if self.closed_loop:
                self._go_idle()
                self._event("info", "state_idle", "CLOSED_LOOP_CONTROL -> IDLE on request")
            return True
        if requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.closed_loop:
                return True
            if self.error:
                self.error |= AxisError.INVALID_STATE
                self._event("warning", "rejected_axis_state",
                            f"CLOSED_LOOP_CONTROL refused, axis_error=0x{int(self.error):X} (send Clear_Errors first)")
                return False
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.pi.reset()
            self.vel_setpoint = 0.0
            self.watchdog.feed(now)
            self._event("info", "state_closed_loop", "IDLE -> CLOSED_LOOP_CONTROL")
            return True
        self._fail(AxisError.INVALID_STATE, "rejected_axis_state", f"requested state {requested} is not emulated")
        return False

    def set_controller_mode(self, control_mode: int, input_mode: int) -> bool:
        if control_mode != ControlMode.VELOCITY_CONTROL or input_mode not in SUPPORTED_INPUT_MODES:
            self._event("warning", "rejected_controller_mode",
                        f"Set_Controller_Mode({control_mode}, {input_mode}) rejected: only control mode 2 "
                        "(VELOCITY_CONTROL) with input mode 1 (PASSTHROUGH) or 2 (VEL_RAMP) is supported")
            return False
        self.control_mode = ControlMode(control_mode)
        self.input_mode = InputMode(input_mode)
        return True

    def set_input_vel(self, input_vel: float, torque_ff: float, now: float) -> bool:
        valid = (math.isfinite(input_vel) and math.isfinite(torque_ff)
                 and abs(input_vel) <= MAX_ABS_INPUT_VEL and abs(torque_ff) <= MAX_ABS_TORQUE_FF)
        if not valid:
            self._event("warning", "rejected_input_vel",
                        f"Set_Input_Vel({input_vel!r} turns/s, {torque_ff!r} Nm) rejected: must be finite, "
                        f"|vel| <= {MAX_ABS_INPUT_VEL:g} turns/s, |torque_ff| <= {MAX_ABS_TORQUE_FF:g} Nm")
            return False
        self.input_vel = input_vel
        self.torque_ff = torque_ff
        self.watchdog.feed(now)
        return True

    def set_limits(self, vel_limit: float, current_limit: float) -> bool:
        if not (math.isfinite(vel_limit) and math.isfinite(current_limit) and vel_limit > 0 and current_limit > 0
                and vel_limit <= MAX_ABS_INPUT_VEL):
            self._event("warning", "rejected_limits",
                        f"Set_Limits({vel_limit!r} turns/s, {current_limit!r} A) rejected: both must be finite and > 0,"
                        f" vel_limit <= {MAX_ABS_INPUT_VEL:g} turns/s")
            return False
        self.vel_limit = vel_limit
        self.current_limit = current_limit
        return True

    def estop(self) -> bool:
        self._fail(AxisError.ESTOP_REQUESTED, "estop", "Estop")
        return True

    def clear_errors(self) -> bool:
        if self.error:
            self._event("info", "errors_cleared", f"Clear_Errors: axis_error 0x{int(self.error):X} -> 0")
        self.error = AxisError.NONE
        return True

    # ---- one control step ---------------------------------------------------------------------------------------

    def update(self, now: float, dt: float, vel_estimate: float, torque_constant: float) -> float:
        """Watchdog check, setpoint and PI for one step; returns the motor current [A] (0 when IDLE).

        vel_estimate is the encoder PLL speed [motor turns/s], torque_constant Kt [Nm/A] converts torque_ff to current.
        """
        if self.state != CLOSED:  # (the closed_loop property, inlined: this runs every step of both axes)
            self.current = 0.0
            return 0.0
        if self.watchdog.expired(now):
            self._fail(AxisError.WATCHDOG_TIMER_EXPIRED, "watchdog_expired",
                       f"watchdog expired: no valid Set_Input_Vel for more than {self.watchdog.timeout:g} s")
            self.current = 0.0
            return 0.0
        target = self.input_vel
        if self.input_mode == InputMode.VEL_RAMP:
            max_step = self.vel_ramp_rate * dt
            target = self.vel_setpoint + clamp(target - self.vel_setpoint, -max_step, max_step)
        self.vel_setpoint = clamp(target, -self.vel_limit, self.vel_limit)
        error = TAU * (self.vel_setpoint - vel_estimate)  # [rad/s]
        self.current = self.pi.update(error, dt, self.current_limit, self.torque_ff / torque_constant)
        return self.current
