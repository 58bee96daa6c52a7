"""Differential-drive kinematics (11.14) and its inverse: wheel angular speeds <-> unicycle inputs (v, omega).

v = r (omega_R + omega_L) / 2, omega = r (omega_R - omega_L) / d (11.14); inverted for the wheel commands, integrated
over an interval for odometry's increments.
Derivation: docs/kinematics.md#diff-drive
"""

from __future__ import annotations

from typing import NamedTuple

from stack.core.geometry import Twist2D


class WheelSpeeds(NamedTuple):
    left: float  # omega_L [rad/s at the wheel]
    right: float  # omega_R [rad/s at the wheel]


class DiffDrive(NamedTuple):
    wheel_radius: float  # r [m]
    wheel_separation: float  # d [m]

    def twist(self, wheels: WheelSpeeds) -> Twist2D:
        """(11.14)."""
        r, d = self.wheel_radius, self.wheel_separation
        return Twist2D(r * (wheels.right + wheels.left) / 2.0, r * (wheels.right - wheels.left) / d)

    def wheel_speeds(self, twist: Twist2D) -> WheelSpeeds:
        """Inverse of (11.14)."""
        r, half_d = self.wheel_radius, self.wheel_separation / 2.0
        return WheelSpeeds((twist.v - twist.omega * half_d) / r, (twist.v + twist.omega * half_d) / r)

    def increments(self, dphi_left: float, dphi_right: float) -> tuple[float, float]:
        """Wheel rotations over an interval -> (v T_s, omega T_s), (11.14) integrated (spec notes, section 11.7)."""
        r, d = self.wheel_radius, self.wheel_separation
        return r * (dphi_right + dphi_left) / 2.0, r * (dphi_right - dphi_left) / d
