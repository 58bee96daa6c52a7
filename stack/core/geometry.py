"""Planar poses and twists (REP-103: x forward, y left, theta counter-clockwise) and the one angle-wrapping helper.

`Twist2D` holds the unicycle inputs (v, omega) of (11.13); every angle is wrapped to (-pi, pi] by `wrap_angle`.
Derivation: docs/kinematics.md#geometry
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wrap_angle(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if wrapped == -math.pi else wrapped


def wrap_angles(angles: ArrayLike) -> NDArray[np.float64]:
    """`wrap_angle` elementwise: wrap to (-pi, pi]."""
    wrapped = np.remainder(np.asarray(angles, dtype=np.float64) + math.pi, 2.0 * math.pi) - math.pi  # [-pi, pi)
    return np.where(wrapped <= -math.pi, wrapped + 2.0 * math.pi, wrapped)


class Pose2D(NamedTuple):
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]

    def relative_to(self, frame: Pose2D) -> Pose2D:
        """This pose expressed in the frame attached to `frame`."""
        dx, dy = self.x - frame.x, self.y - frame.y
        c, s = math.cos(frame.theta), math.sin(frame.theta)
        return Pose2D(c * dx + s * dy, -s * dx + c * dy, wrap_angle(self.theta - frame.theta))

    def distance_to(self, other: Pose2D) -> float:
        return math.hypot(other.x - self.x, other.y - self.y)


class Twist2D(NamedTuple):
    v: float  # driving velocity [m/s]
    omega: float  # steering velocity [rad/s]
