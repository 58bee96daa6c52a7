"""(2,3) chained form of the unicycle: coordinate changes (11.23) and (11.52), input change (11.24), with inverses.

(11.52) is (11.23) in a frame at the start position with its angle from the goal heading; `ChainedOrigin(0, 0, 0)`
gives back (11.23). The inverses keep the angle unwrapped, so a path planned in z stays continuous in theta.
Derivation: docs/kinematics.md#chained-form
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.geometry import Pose2D, Twist2D


class ChainedState(NamedTuple):
    z1: float
    z2: float
    z3: float


class ChainedInputs(NamedTuple):
    v1: float
    v2: float


class ChainedOrigin(NamedTuple):
    """The reference of (11.52): start position (x_i, y_i) and goal heading theta_f; all zero for (11.23)."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0


ORIGIN_11_23 = ChainedOrigin()


def to_chained(pose: Pose2D) -> ChainedState:
    """(11.23)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    return ChainedState(pose.theta, pose.x * c + pose.y * s, pose.x * s - pose.y * c)


def from_chained(z: ChainedState) -> Pose2D:
    """Inverse of (11.23)."""
    c, s = math.cos(z.z1), math.sin(z.z1)
    return Pose2D(z.z2 * c + z.z3 * s, z.z2 * s - z.z3 * c, z.z1)


def origin_11_52(start: Pose2D, goal_theta: float) -> ChainedOrigin:
    """The origin of (11.52) for a plan from `start` to a goal with heading `goal_theta`."""
    return ChainedOrigin(start.x, start.y, goal_theta)


def to_chained_relative(pose: Pose2D, origin: ChainedOrigin) -> ChainedState:
    """(11.52): z1 = theta - theta_f, (z2, z3) as (11.23) of the position relative to (x_i, y_i)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = pose.x - origin.x, pose.y - origin.y
    return ChainedState(pose.theta - origin.theta, dx * c + dy * s, dx * s - dy * c)


def from_chained_relative(z: ChainedState, origin: ChainedOrigin) -> Pose2D:
    """Inverse of (11.52): theta = z1 + theta_f, x = x_i + z2 cos(theta) + z3 sin(theta), y = y_i + z2 sin - z3 cos."""
    theta = z.z1 + origin.theta
    c, s = math.cos(theta), math.sin(theta)
    return Pose2D(origin.x + z.z2 * c + z.z3 * s, origin.y + z.z2 * s - z.z3 * c, theta)


def from_chained_arrays(z1: ArrayLike, z2: ArrayLike, z3: ArrayLike,
                        origin: ChainedOrigin = ORIGIN_11_23) -> tuple[NDArray[np.float64], ...]:
    """Inverse of (11.52) (of (11.23) with the default origin) on arrays: (x, y, theta), theta unwrapped."""
    theta = np.asarray(z1, dtype=np.float64) + origin.theta
    z2, z3 = np.asarray(z2, dtype=np.float64), np.asarray(z3, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    return origin.x + z2 * c + z3 * s, origin.y + z2 * s - z3 * c, theta


def inputs_to_unicycle(z: ChainedState, u: ChainedInputs) -> Twist2D:
    """(11.24): v = v2 + z3 v1, omega = v1 (z from (11.23) or (11.52))."""
    return Twist2D(u.v2 + z.z3 * u.v1, u.v1)


def inputs_from_unicycle(z: ChainedState, twist: Twist2D) -> ChainedInputs:
    """Inverse of (11.24): v1 = omega, v2 = v - z3 omega."""
    return ChainedInputs(twist.omega, twist.v - z.z3 * twist.omega)
