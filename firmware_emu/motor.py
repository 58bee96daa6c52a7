"""One wheel's DC motor and drive train, and the velocity PI loop that drives it (pure, deterministic).

Owns one shaft's speed omega [rad/s] and angle theta [rad] (semi-implicit Euler, time-stepping Coulomb friction) and
the velocity PI integrator [A] (anti-windup by conditional integration); time steps are passed in.
Details: docs/emulator.md#motor
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trundle.config import Config


@dataclass(frozen=True)
class MotorParams:
    inertia: float  # J_eff at the motor shaft [kg m^2]
    torque_constant: float  # Kt [Nm/A]
    viscous_friction: float  # b [Nm/(rad/s)]
    coulomb_friction: float  # tau_c [Nm]

    @classmethod
    def from_config(cls, cfg: Config) -> MotorParams:
        emu, robot = cfg.emulator, cfg.robot
        return cls(
            inertia=effective_inertia(emu.rotor_inertia, emu.robot_mass, robot.wheel_radius, robot.gear_ratio),
            torque_constant=emu.torque_constant,
            viscous_friction=emu.viscous_friction,
            coulomb_friction=emu.coulomb_friction,
        )


def effective_inertia(rotor_inertia: float, robot_mass: float, wheel_radius: float, gear_ratio: float) -> float:
    """J_eff = J_rotor + (m / 2) r^2 / N^2 [kg m^2]."""
    return rotor_inertia + (robot_mass / 2.0) * wheel_radius**2 / gear_ratio**2


def step_shaft(omega: float, angle: float, current: float, dt: float, p: MotorParams) -> tuple[float, float]:
    """One semi-implicit Euler step of the shaft under motor current `current` [A]; returns (omega, angle)."""
    j = p.inertia
    omega_free = (omega + dt * p.torque_constant * current / j) / (1.0 + dt * p.viscous_friction / j)
    impulse = dt * p.coulomb_friction / j
    # Friction can absorb all the momentum in this step: the shaft sticks at exactly 0.
    omega_next = 0.0 if abs(omega_free) <= impulse else omega_free - math.copysign(impulse, omega_free)
    return omega_next, angle + dt * omega_next


class Motor:
    """Shaft state of one motor; `step` integrates it under a current command."""

    __slots__ = ("_coeffs", "angle", "current", "omega", "params")

    def __init__(self, params: MotorParams, omega: float = 0.0, angle: float = 0.0) -> None:
        self.params = params
        self.omega = omega  # [rad/s]
        self.angle = angle  # [rad], unbounded
        self.current = 0.0  # last applied current [A]
        self._coeffs: tuple[float, float, float, float, float] | None = None  # (dt, dt Kt, 1 + dt b / J, impulse, J)

    @property
    def torque(self) -> float:
        """Electromagnetic torque Kt I of the last step [Nm]."""
        return self.params.torque_constant * self.current

    def step(self, current: float, dt: float) -> float:
        """Advance by dt under `current` [A]; returns the angle increment of the step [rad].

        `step_shaft` with its per-dt terms computed once (the emulator's dt is fixed): the same operations in the same
        order, so the same bits, at a third of the cost."""
        c = self._coeffs
        if c is None or c[0] != dt:
            p = self.params
            c = self._coeffs = (dt, dt * p.torque_constant, 1.0 + dt * p.viscous_friction / p.inertia,
                                dt * p.coulomb_friction / p.inertia, p.inertia)
        _, dt_kt, damping, impulse, j = c
        self.current = current
        omega_free = (self.omega + dt_kt * current / j) / damping
        omega = 0.0 if abs(omega_free) <= impulse else omega_free - math.copysign(impulse, omega_free)
        self.omega = omega
        before = self.angle
        self.angle = before + dt * omega
        return self.angle - before


def clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


class VelocityPI:
    """Velocity PI with output clamp and conditional-integration anti-windup (see module docstring)."""

    __slots__ = ("integrator", "ki", "kp")

    def __init__(self, kp: float, ki: float) -> None:
        self.kp = kp  # [A/(rad/s)]
        self.ki = ki  # [A/rad]
        self.integrator = 0.0  # [A]

    def reset(self) -> None:
        self.integrator = 0.0

    def update(self, error: float, dt: float, limit: float, feedforward: float = 0.0) -> float:
        """Current command [A] for velocity error `error` [rad/s], clamped to +-limit [A]."""
        unsat = self.kp * error + self.integrator + feedforward
        out = clamp(unsat, -limit, limit)
        if out == unsat or (unsat > limit and error < 0.0) or (unsat < -limit and error > 0.0):
            self.integrator = clamp(self.integrator + self.ki * dt * error, -limit, limit)
        return out
