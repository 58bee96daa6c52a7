"""Trajectory tracking by input/output linearization of the unicycle (11.74)-(11.77), section 11.6.1.

Point B at signed distance b on the sagittal axis: T(theta) of (11.74) is invertible for b != 0, giving (11.75) and
the decoupled linear laws (11.76), (11.77); B's reference may have corners, at the price of omega ~ |u| / |b|.
Derivation: docs/control.md#io-linearization
"""

from __future__ import annotations

import math
from typing import NamedTuple

from stack.core.geometry import Pose2D, Twist2D


class PointReference(NamedTuple):
    """Desired position and velocity of point B at one instant."""

    x: float  # y1d [m]
    y: float  # y2d [m]
    xdot: float  # y1d' [m/s]
    ydot: float  # y2d' [m/s]


class IOLinearizationGains(NamedTuple):
    k1: float  # on the x component of B's error [1/s]
    k2: float  # on the y component [1/s]


def point_b(pose: Pose2D, b: float) -> tuple[float, float]:
    """The outputs (y1, y2) = (x + b cos(theta), y + b sin(theta)): point B, signed distance b on the sagittal axis."""
    return pose.x + b * math.cos(pose.theta), pose.y + b * math.sin(pose.theta)


def output_velocity(theta: float, twist: Twist2D, b: float) -> tuple[float, float]:
    """[y1', y2'] = T(theta) [v, omega] (11.74): the velocity of point B under the twist."""
    c, s = math.cos(theta), math.sin(theta)
    return c * twist.v - b * s * twist.omega, s * twist.v + b * c * twist.omega


def linearizing_input(theta: float, u1: float, u2: float, b: float) -> Twist2D:
    """[v, omega] = T^-1(theta) [u1, u2], the input transformation that yields (11.75); b != 0."""
    c, s = math.cos(theta), math.sin(theta)
    return Twist2D(c * u1 + s * u2, (-s * u1 + c * u2) / b)


class IOLinearizationController:
    """(11.76)(11.77) through T^-1(theta): point B at distance b tracks a Cartesian reference (position, velocity)."""

    def __init__(self, b: float, gains: IOLinearizationGains) -> None:
        if not (math.isfinite(b) and b != 0.0):
            raise ValueError(f"b must be finite and non-zero (T(theta) in (11.74) has determinant b), got {b}")
        if not (gains.k1 > 0.0 and gains.k2 > 0.0):
            raise ValueError(f"(11.76)(11.77) need k1, k2 > 0, got {gains}")
        self.b = b
        self.gains = gains

    def auxiliary_input(self, pose: Pose2D, reference: PointReference) -> tuple[float, float]:
        """(u1, u2) of (11.76)(11.77): reference velocity of B plus proportional feedback on B's position error."""
        y1, y2 = point_b(pose, self.b)
        return (reference.xdot + self.gains.k1 * (reference.x - y1),
                reference.ydot + self.gains.k2 * (reference.y - y2))

    def control(self, pose: Pose2D, reference: PointReference) -> Twist2D:
        """The unicycle twist (v, omega) = T^-1(theta) (u1, u2)."""
        u1, u2 = self.auxiliary_input(pose, reference)
        return linearizing_input(pose.theta, u1, u2, self.b)
