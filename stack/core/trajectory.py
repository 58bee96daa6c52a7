"""The two shapes every planner hands out: a geometric path q(s) and a time-stamped trajectory q(t).

`GeometricPath`: samples of (11.41) with the geometric inputs of (11.42); `Trajectory`: with a timing law
(11.43)(11.44), evaluated at any t by linear interpolation.
Derivation: docs/planning.md#trajectory
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.core.geometry import Pose2D, Twist2D, wrap_angle

Array = NDArray[np.float64]


def _check_samples(kind: str, *arrays: Array) -> None:
    n = len(arrays[0])
    if n < 2 or any(len(a) != n for a in arrays):
        raise ValueError(f"a {kind} needs at least two samples and arrays of equal length")


@dataclass(frozen=True)
class GeometricPath:
    s: Array  # path parameter, increasing
    x: Array  # [m]
    y: Array  # [m]
    theta: Array  # [rad], continuous along the path (not wrapped)
    v: Array  # v~(s) = signed d(arc length)/ds [m per unit s]
    w: Array  # w~(s) = d theta / ds [rad per unit s]

    def __post_init__(self) -> None:
        _check_samples("path", self.s, self.x, self.y, self.theta, self.v, self.w)

    @property
    def start(self) -> Pose2D:
        return Pose2D(float(self.x[0]), float(self.y[0]), wrap_angle(float(self.theta[0])))

    @property
    def end(self) -> Pose2D:
        return Pose2D(float(self.x[-1]), float(self.y[-1]), wrap_angle(float(self.theta[-1])))

    def length(self) -> float:
        """Arc length [m], integrating |v~| ds with the trapezoid rule."""
        return float(np.trapezoid(np.abs(self.v), self.s))

    def poses(self) -> list[Pose2D]:
        return [Pose2D(float(a), float(b), wrap_angle(float(c))) for a, b, c in
                zip(self.x, self.y, self.theta, strict=True)]


@dataclass(frozen=True)
class Trajectory:
    t: Array  # [s], increasing, t[0] = 0
    x: Array
    y: Array
    theta: Array  # continuous (not wrapped)
    v: Array  # [m/s]
    w: Array  # [rad/s]

    def __post_init__(self) -> None:
        _check_samples("trajectory", self.t, self.x, self.y, self.theta, self.v, self.w)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def pose(self, t: float) -> Pose2D:
        tc = min(max(t, float(self.t[0])), float(self.t[-1]))
        return Pose2D(float(np.interp(tc, self.t, self.x)), float(np.interp(tc, self.t, self.y)),
                      wrap_angle(float(np.interp(tc, self.t, self.theta))))

    def twist(self, t: float) -> Twist2D:
        """(v, w) at time t; zero outside [t0, tf] (the robot rests before and after)."""
        if t < self.t[0] or t > self.t[-1]:
            return Twist2D(0.0, 0.0)
        return Twist2D(float(np.interp(t, self.t, self.v)), float(np.interp(t, self.t, self.w)))

    @classmethod
    def from_poses(cls, t: Array, x: Array, y: Array, theta: Array) -> Trajectory:
        """A trajectory from timed poses alone (a received nav_msgs/Path): the inputs by finite differences.

        Over each interval [t_k, t_k+1] the unicycle (11.13) moves along the chord: v_k = +-|p_k+1 - p_k| / dt, signed
        by the chord's projection on the mean heading (backward motion), w_k = (theta_k+1 - theta_k) / dt with theta
        unwrapped. The last sample repeats the last interval's inputs; times are shifted so t[0] = 0.
        """
        t = np.asarray(t, dtype=np.float64)
        if len(t) < 2:
            raise ValueError("a trajectory needs at least two poses with strictly increasing stamps")
        t = t - t[0]
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        theta = np.unwrap(np.asarray(theta, dtype=np.float64))
        dt = np.diff(t)
        if not (dt > 0).all():
            raise ValueError("a trajectory needs at least two poses with strictly increasing stamps")
        dx, dy, dth = np.diff(x), np.diff(y), np.diff(theta)
        mid = theta[:-1] + dth / 2
        sign = np.where(dx * np.cos(mid) + dy * np.sin(mid) < 0.0, -1.0, 1.0)
        v = sign * np.hypot(dx, dy) / dt
        w = dth / dt
        return cls(t, x, y, theta, np.append(v, v[-1]), np.append(w, w[-1]))

    def peak_speeds(self) -> tuple[float, float]:
        return float(np.max(np.abs(self.v))), float(np.max(np.abs(self.w)))
