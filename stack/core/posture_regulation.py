"""Posture regulation in polar coordinates (11.80)-(11.82).

The pose in the goal frame as (rho, gamma, delta); v (11.81) and omega (11.82) drive all three to zero for k1, k2 > 0
(k3 > 0 gives a Lyapunov function).
Derivation: docs/control.md#posture-regulation
"""

from __future__ import annotations

import math
from typing import NamedTuple

from stack.core.geometry import Pose2D, Twist2D, wrap_angle


class PolarError(NamedTuple):
    rho: float  # [m]
    gamma: float  # pointing error [rad]
    delta: float  # [rad]


class PostureGains(NamedTuple):
    k1: float
    k2: float
    k3: float


def polar_error(pose: Pose2D, goal: Pose2D) -> PolarError:
    """(rho, gamma, delta) of `pose` relative to `goal` (Fig. 11.18)."""
    rel = pose.relative_to(goal)
    rho = math.hypot(rel.x, rel.y)
    if rho == 0.0:
        # Angles are undefined at the origin; take the robot as already pointing at it.
        return PolarError(0.0, 0.0, rel.theta)
    gamma = wrap_angle(math.atan2(rel.y, rel.x) - rel.theta + math.pi)
    return PolarError(rho, gamma, wrap_angle(gamma + rel.theta))


def _sinc(x: float) -> float:
    return 1.0 - x * x / 6.0 if abs(x) < 1e-4 else math.sin(x) / x


def posture_control(error: PolarError, gains: PostureGains) -> Twist2D:
    """(11.81), (11.82)."""
    rho, gamma, delta = error
    v = gains.k1 * rho * math.cos(gamma)
    omega = gains.k2 * gamma + gains.k1 * _sinc(gamma) * math.cos(gamma) * (gamma + gains.k3 * delta)
    return Twist2D(v, omega)


class RegulatorOutput(NamedTuple):
    twist: Twist2D
    error: PolarError
    arrived: bool


class PostureRegulator:
    """(11.81)(11.82) toward one goal, with arrival detection.

    The goal counts as reached inside (position, heading) tolerance; the robot then holds still until it is pushed out
    by more than twice the tolerance (hysteresis, so noise at the edge does not restart the approach).
    """

    def __init__(self, gains: PostureGains, position_tolerance: float, heading_tolerance: float) -> None:
        self.gains = gains
        self.position_tolerance = position_tolerance
        self.heading_tolerance = heading_tolerance
        self.arrived = False

    def reset(self) -> None:
        self.arrived = False

    def update(self, pose: Pose2D, goal: Pose2D) -> RegulatorOutput:
        error = polar_error(pose, goal)
        heading = abs(wrap_angle(pose.theta - goal.theta))
        scale = 2.0 if self.arrived else 1.0
        self.arrived = error.rho <= scale * self.position_tolerance and heading <= scale * self.heading_tolerance
        twist = Twist2D(0.0, 0.0) if self.arrived else posture_control(error, self.gains)
        return RegulatorOutput(twist, error, self.arrived)
