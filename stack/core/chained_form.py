"""(2,3) chained form of the unicycle: coordinate change (11.23) and input change (11.24), with their inverses.

z1 = theta, z2 = x cos(theta) + y sin(theta), z3 = x sin(theta) - y cos(theta)        (11.23)
v = v2 + z3 v1, omega = v1   so that   z1' = v1, z2' = v2, z3' = z2 v1                 (11.24)
"""

from __future__ import annotations

import math
from typing import NamedTuple

from stack.core.geometry import Pose2D, Twist2D


class ChainedState(NamedTuple):
    z1: float
    z2: float
    z3: float


class ChainedInputs(NamedTuple):
    v1: float
    v2: float


def to_chained(pose: Pose2D) -> ChainedState:
    """(11.23)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    return ChainedState(pose.theta, pose.x * c + pose.y * s, pose.x * s - pose.y * c)


def from_chained(z: ChainedState) -> Pose2D:
    """Inverse of (11.23)."""
    c, s = math.cos(z.z1), math.sin(z.z1)
    return Pose2D(z.z2 * c + z.z3 * s, z.z2 * s - z.z3 * c, z.z1)


def inputs_to_unicycle(z: ChainedState, u: ChainedInputs) -> Twist2D:
    """(11.24): v = v2 + z3 v1, omega = v1."""
    return Twist2D(u.v2 + z.z3 * u.v1, u.v1)


def inputs_from_unicycle(z: ChainedState, twist: Twist2D) -> ChainedInputs:
    """Inverse of (11.24): v1 = omega, v2 = v - z3 omega."""
    return ChainedInputs(twist.omega, twist.v - z.z3 * twist.omega)
