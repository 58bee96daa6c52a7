"""Odometric localization (section 11.7 of the chapter, restated in the spec notes): the pose from the wheel encoders.

The increments ds = v_k T_s, dtheta = omega_k T_s come straight from the wheel rotations through (11.14); Euler,
second-order Runge-Kutta or exact integration (written with sinc(dtheta/2): smooth as dtheta -> 0).
Derivation: docs/kinematics.md#odometry
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D, wrap_angle

INT32_MOD = 1 << 32


def _sinc_half(dtheta: float) -> float:
    """sin(dtheta/2) / (dtheta/2), series near 0 (error < 1e-18 for |dtheta| < 1e-4)."""
    h = dtheta / 2.0
    if abs(h) < 1e-4:
        return 1.0 - h * h / 6.0
    return math.sin(h) / h


def step_euler(pose: Pose2D, ds: float, dtheta: float) -> Pose2D:
    return Pose2D(pose.x + ds * math.cos(pose.theta), pose.y + ds * math.sin(pose.theta),
                  wrap_angle(pose.theta + dtheta))


def step_rk2(pose: Pose2D, ds: float, dtheta: float) -> Pose2D:
    mid = pose.theta + dtheta / 2.0
    return Pose2D(pose.x + ds * math.cos(mid), pose.y + ds * math.sin(mid), wrap_angle(pose.theta + dtheta))


def step_exact(pose: Pose2D, ds: float, dtheta: float) -> Pose2D:
    # (ds/dtheta)(sin(th+dth) - sin(th)) = ds sinc(dth/2) cos(th + dth/2), likewise for y.
    mid = pose.theta + dtheta / 2.0
    chord = ds * _sinc_half(dtheta)
    return Pose2D(pose.x + chord * math.cos(mid), pose.y + chord * math.sin(mid), wrap_angle(pose.theta + dtheta))


STEPS: dict[str, Callable[[Pose2D, float, float], Pose2D]] = {
    "euler": step_euler,
    "rk2": step_rk2,
    "exact": step_exact,
}


def tick_delta(new: int, old: int) -> int:
    """Difference of two int32 encoder counts, correct across wrap-around."""
    d = (new - old) % INT32_MOD
    return d - INT32_MOD if d >= INT32_MOD // 2 else d


class Calibration(NamedTuple):
    """Multipliers on the nominal left and right wheel radius and on the wheel separation (1.0 = nominal)."""

    left_radius: float = 1.0
    right_radius: float = 1.0
    separation: float = 1.0


class TickOdometry:
    """Integrates the pose from successive (left, right) encoder counts; pure and deterministic.

    Counts are positive forward (the caller applies the motor mount direction). A calibrated wheel radius r_L, r_R
    and separation d enter (11.14) as ds = (r_R dphi_R + r_L dphi_L) / 2, dtheta = (r_R dphi_R - r_L dphi_L) / d.
    """

    def __init__(self, drive: DiffDrive, counts_per_wheel_turn: float, method: str = "exact",
                 pose: Pose2D | None = None, calibration: Calibration | None = None) -> None:
        if method not in STEPS:
            raise ValueError(f"odometry method must be one of {sorted(STEPS)}, got '{method}'")
        cal = calibration or Calibration()
        if not all(math.isfinite(m) and m > 0 for m in cal):
            raise ValueError(f"calibration multipliers must be finite and > 0, got {tuple(cal)}")
        self.calibration = cal
        # (11.14) with the separation scaled; the radius multipliers scale each wheel's rotation
        self.drive = DiffDrive(drive.wheel_radius, drive.wheel_separation * cal.separation)
        self.rad_per_count = 2.0 * math.pi / counts_per_wheel_turn
        self.step = STEPS[method]
        self.pose = pose if pose is not None else Pose2D(0.0, 0.0, 0.0)
        self._last: tuple[int, int] | None = None
        self.stamp: float | None = None  # stamp of the last accepted counts [s]
        self.twist = Twist2D(0.0, 0.0)  # mean (v, omega) over the last interval, from stamps

    def update(self, left_count: int, right_count: int, stamp: float) -> bool:
        """Integrate one pair of counts; returns False (and changes nothing) for a stamp not after the last one."""
        if self.stamp is not None and not stamp > self.stamp:
            return False
        if self._last is not None and self.stamp is not None:
            dphi_l = tick_delta(left_count, self._last[0]) * self.rad_per_count * self.calibration.left_radius
            dphi_r = tick_delta(right_count, self._last[1]) * self.rad_per_count * self.calibration.right_radius
            ds, dtheta = self.drive.increments(dphi_l, dphi_r)
            self.pose = self.step(self.pose, ds, dtheta)
            dt = stamp - self.stamp
            self.twist = Twist2D(ds / dt, dtheta / dt)
        self._last = (left_count, right_count)
        self.stamp = stamp
        return True

    def snapshot(self) -> OdometryState | None:
        """What a restarted integrator needs to go on in the same odom frame (None before the first counts)."""
        if self._last is None or self.stamp is None:
            return None
        return OdometryState(self.stamp, self.pose.x, self.pose.y, self.pose.theta, *self._last)

    def resume(self, state: OdometryState) -> None:
        """Go on from `state`: the next counts integrate the wheel rotation since it (counts are absolute)."""
        self.pose = Pose2D(state.x, state.y, state.theta)
        self._last = (state.left_count, state.right_count)
        self.stamp = state.stamp
        self.twist = Twist2D(0.0, 0.0)


class OdometryState(NamedTuple):
    """The integrator's state after some counts: their stamp [s], the pose in frame odom, the counts themselves."""

    stamp: float
    x: float
    y: float
    theta: float
    left_count: int
    right_count: int
