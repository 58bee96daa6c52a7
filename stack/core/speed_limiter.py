"""Velocity saturation that keeps the curvature: one common scale on v and omega.

Bounds on |v|, |omega| and, through the inverse of (11.14), on the wheel speeds (chapter problem 11.9); one scale keeps
omega / v, so the robot keeps its path and only the timing changes.
Derivation: docs/control.md#speed-limiter
"""

from __future__ import annotations

import math
from typing import NamedTuple

from stack.core.diff_drive import DiffDrive, WheelSpeeds
from stack.core.geometry import Twist2D

HUGE = 1e100  # [m/s or rad/s] far above any robot, far below where (v +- omega d/2) / r overflows


class SpeedLimits(NamedTuple):
    v_max: float  # [m/s]
    omega_max: float  # [rad/s]
    wheel_max: float  # [rad/s at the wheel]


def limit(twist: Twist2D, drive: DiffDrive, limits: SpeedLimits) -> tuple[Twist2D, WheelSpeeds, float]:
    """The saturated twist, its wheel speeds and the scale factor applied (1.0 when within bounds).

    A non-finite twist is replaced by zero (scale 0.0): never command NaN to the wheels. A huge finite one (a
    controller's 1e308) is first brought down by a common factor, so the wheel speeds of (11.14) cannot overflow.
    """
    if not (math.isfinite(twist.v) and math.isfinite(twist.omega)):
        return Twist2D(0.0, 0.0), WheelSpeeds(0.0, 0.0), 0.0
    pre = 1.0
    biggest = max(abs(twist.v), abs(twist.omega))
    if biggest > HUGE:
        pre = HUGE / biggest
        twist = Twist2D(twist.v * pre, twist.omega * pre)
    wheels = drive.wheel_speeds(twist)
    ratios = [abs(twist.v) / limits.v_max, abs(twist.omega) / limits.omega_max,
              max(abs(wheels.left), abs(wheels.right)) / limits.wheel_max]
    worst = max(ratios)
    if worst <= 1.0:
        return twist, wheels, pre
    scale = 1.0 / worst
    return (Twist2D(twist.v * scale, twist.omega * scale),
            WheelSpeeds(wheels.left * scale, wheels.right * scale), scale * pre)
