"""Cartesian regulation of the unicycle (11.78)(11.79), section 11.6.2: drive the robot to a position, any heading.

v from the position error projected on the sagittal axis, omega from the pointing error (wrapped): e_p -> 0 from any
start, with at most one motion inversion (Fig. 11.19); the command is zero exactly at the goal.
Derivation: docs/control.md#cartesian-regulation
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
