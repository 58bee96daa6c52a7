"""Cartesian regulation of the unicycle (11.78)(11.79), section 11.6.2: drive the robot to a position, any heading.

For a goal at the origin the chapter's law is

v = -k1 (x cos(theta) + y sin(theta))          (11.78)
omega = k2 (Atan2(y, x) - theta + pi)          (11.79)

with k1, k2 > 0: v is proportional to the projection of the Cartesian error e_p = -[x, y] on the sagittal axis, omega
to the pointing error (the angle from the heading to e_p), here wrapped to (-pi, pi] so the robot turns the short
way. V = (x^2 + y^2) / 2 gives V' = -k1 (x cos(theta) + y sin(theta))^2 and, via Barbalat, e_p -> 0 from any start;
the final heading depends on the approach direction. The robot ends in forward motion after at most one motion
inversion (Fig. 11.19).

Any goal position is handled by expressing the robot position relative to it; the law is invariant under rotations,
so the goal's orientation (if any) is irrelevant and ignored. Exactly at the goal Atan2(0, 0) is undefined: the
regulator then commands zero (v in (11.78) is zero there anyway).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from stack.core.geometry import Pose2D, Twist2D, wrap_angle


class CartesianGains(NamedTuple):
    k1: float  # on the sagittal projection of the position error [1/s]
    k2: float  # on the pointing error [1/s]


def pointing_error(pose: Pose2D, goal_x: float, goal_y: float) -> float | None:
    """Atan2(y, x) - theta + pi wrapped to (-pi, pi], with (x, y) the robot position relative to the goal (11.79).

    The angle from the robot's heading to the vector e_p from the robot to the goal; None at the goal, where it is
    undefined.
    """
    x, y = pose.x - goal_x, pose.y - goal_y
    if x == 0.0 and y == 0.0:
        return None
    return wrap_angle(math.atan2(y, x) - pose.theta + math.pi)


class CartesianRegulator:
    """(11.78)(11.79) toward a goal position; a Pose2D goal's heading is ignored."""

    def __init__(self, gains: CartesianGains) -> None:
        if not (gains.k1 > 0.0 and gains.k2 > 0.0):
            raise ValueError(f"(11.78)(11.79) need k1, k2 > 0, got {gains}")
        self.gains = gains

    def control(self, pose: Pose2D, goal: Pose2D | tuple[float, float]) -> Twist2D:
        gx, gy = goal[0], goal[1]
        gamma = pointing_error(pose, gx, gy)
        if gamma is None:
            return Twist2D(0.0, 0.0)
        x, y = pose.x - gx, pose.y - gy
        v = -self.gains.k1 * (x * math.cos(pose.theta) + y * math.sin(pose.theta))
        return Twist2D(v, self.gains.k2 * gamma)
