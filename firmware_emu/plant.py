"""The vehicle plant (pure): ground-truth pose and twist of the unicycle driven by the two wheels.

Owns the ground-truth pose (x, y, theta) in frame world and the last body twist (v, omega): (11.14), and the unicycle
(11.13) integrated in closed form per step, written apart from the stack's odometry on purpose.
Details: docs/emulator.md#plant
"""

from __future__ import annotations

import math

from stack.core.diff_drive import DiffDrive, WheelSpeeds
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from trundle.config import Config

ORIGIN = Pose2D(0.0, 0.0, 0.0)
STRAIGHT = 1e-6  # [rad] below this heading change per step, the arc's chord is its length (error ~ dtheta^2 / 24)


class Plant:
    __slots__ = ("_left", "_motor_omega", "_right", "_th", "_x", "_y", "drive", "gear_ratio", "left_direction",
                 "right_direction")

    def __init__(self, drive: DiffDrive, gear_ratio: float, left_direction: int = 1, right_direction: int = 1,
                 pose: Pose2D = ORIGIN) -> None:
        self.drive = drive
        self.gear_ratio = gear_ratio
        self.left_direction = left_direction
        self.right_direction = right_direction
        self._x, self._y, self._th = float(pose.x), float(pose.y), wrap_angle(float(pose.theta))
        # motor shaft rotation [rad] -> wheel arc length [m], per side: r direction / N
        self._left = drive.wheel_radius * left_direction / gear_ratio
        self._right = drive.wheel_radius * right_direction / gear_ratio
        self._motor_omega = (0.0, 0.0)  # end-of-step motor speeds, left and right [rad/s]

    @classmethod
    def from_config(cls, cfg: Config) -> Plant:
        r = cfg.robot
        return cls(DiffDrive(r.wheel_radius, r.wheel_separation), r.gear_ratio, r.left.direction, r.right.direction,
                   Pose2D(*(float(v) for v in cfg.emulator.initial_pose)))

    def wheel_rotation(self, motor_value: float, direction: int) -> float:
        """Motor angle/speed -> wheel angle/speed: direction * value / N."""
        return direction * motor_value / self.gear_ratio

    def advance(self, dtheta_left: float, dtheta_right: float, omega_left: float, omega_right: float) -> None:
        """Integrate one step from the motor shaft increments [rad] and the end-of-step motor speeds [rad/s]."""
        arc_l, arc_r = self._left * dtheta_left, self._right * dtheta_right  # [m] rolled by each wheel
        ds = 0.5 * (arc_r + arc_l)
        dth = (arc_r - arc_l) / self.drive.wheel_separation
        th = self._th
        if abs(dth) < STRAIGHT:
            mid = th + 0.5 * dth
            self._x += ds * math.cos(mid)
            self._y += ds * math.sin(mid)
        else:
            radius, end = ds / dth, th + dth
            self._x += radius * (math.sin(end) - math.sin(th))
            self._y -= radius * (math.cos(end) - math.cos(th))
        self._th = wrap_angle(th + dth)
        self._motor_omega = (omega_left, omega_right)  # wheels and twist follow when read: 1 step in 10 reads them

    @property
    def pose(self) -> Pose2D:
        """Ground-truth pose at the end of the last step [m, m, rad in (-pi, pi]]."""
        return Pose2D(self._x, self._y, self._th)

    @property
    def wheels(self) -> WheelSpeeds:
        """Wheel speeds at the end of the last step [rad/s at the wheel]."""
        left, right = self._motor_omega
        return WheelSpeeds(self.wheel_rotation(left, self.left_direction),
                           self.wheel_rotation(right, self.right_direction))

    @property
    def twist(self) -> Twist2D:
        """Body twist (v, omega) at the end of the last step, (11.14), written here rather than taken from
        `DiffDrive.twist`, which localization uses: an error shared by both would cancel in every check."""
        w = self.wheels
        r, d = self.drive.wheel_radius, self.drive.wheel_separation
        return Twist2D(0.5 * r * (w.right + w.left), r * (w.right - w.left) / d)
