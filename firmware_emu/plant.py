"""The vehicle plant (pure): ground-truth pose and twist of the unicycle driven by the two wheels.

Owns the ground-truth pose (x, y, theta) in frame world and the last body twist (v, omega). Equations:
- Wheel speed from motor speed through the mount direction and gear ratio N: omega_wheel = direction omega_motor / N,
  and likewise the wheel rotation over a step dphi = direction dtheta_motor / N.
- Differential drive (11.14): v = r (omega_R + omega_L) / 2, omega = r (omega_R - omega_L) / d (stack.core.diff_drive).
- Pose per step: the exact integration of the unicycle (11.13) over the step with the increments
  ds = r (dphi_R + dphi_L) / 2, dtheta = r (dphi_R - dphi_L) / d (stack.core.odometry.step_exact), which is exact for
  wheel speeds constant over the step.
The wheels roll without slip; the robot's mass is in each motor's effective inertia (motor.effective_inertia).
"""

from __future__ import annotations

from stack.core.diff_drive import DiffDrive, WheelSpeeds
from stack.core.geometry import Pose2D, Twist2D
from stack.core.odometry import step_exact
from trundle.config import Config

ORIGIN = Pose2D(0.0, 0.0, 0.0)


class Plant:
    def __init__(self, drive: DiffDrive, gear_ratio: float, left_direction: int = 1, right_direction: int = 1,
                 pose: Pose2D = ORIGIN) -> None:
        self.drive = drive
        self.gear_ratio = gear_ratio
        self.left_direction = left_direction
        self.right_direction = right_direction
        self.pose = pose
        self._motor_omega = (0.0, 0.0)  # end-of-step motor speeds, left and right [rad/s]

    @classmethod
    def from_config(cls, cfg: Config) -> Plant:
        r = cfg.robot
        return cls(DiffDrive(r.wheel_radius, r.wheel_separation), r.gear_ratio, r.left.direction, r.right.direction,
                   Pose2D(*(float(v) for v in cfg.emulator.initial_pose)))

    def wheel_rotation(self, motor_value: float, direction: int) -> float:
        """Motor angle/speed -> wheel angle/speed: direction * value / N."""
        return direction * motor_value / self.gear_ratio

    def advance(self, dtheta_left: float, dtheta_right: float, omega_left: float, omega_right: float) -> Pose2D:
        """Integrate one step from the motor shaft increments [rad] and the end-of-step motor speeds [rad/s]."""
        ds, dth = self.drive.increments(self.wheel_rotation(dtheta_left, self.left_direction),
                                        self.wheel_rotation(dtheta_right, self.right_direction))
        self.pose = step_exact(self.pose, ds, dth)
        self._motor_omega = (omega_left, omega_right)  # wheels and twist follow when read: 1 step in 10 reads them
        return self.pose

    @property
    def wheels(self) -> WheelSpeeds:
        """Wheel speeds at the end of the last step [rad/s at the wheel]."""
        left, right = self._motor_omega
        return WheelSpeeds(self.wheel_rotation(left, self.left_direction),
                           self.wheel_rotation(right, self.right_direction))

    @property
    def twist(self) -> Twist2D:
        """Body twist (v, omega) at the end of the last step, (11.14)."""
        return self.drive.twist(self.wheels)
