"""Reference generation for trajectory tracking (section 11.6.1): desired Cartesian trajectories and their flat outputs.

theta_d, v_d, w_d from (11.58)-(11.60), i.e. (11.45)-(11.47) with s = t, for references admissible by (11.57):
circle, eight, square, line and spin with the chapter's parameters, and any planner's trajectory.
Derivation: docs/planning.md#reference
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from stack.core.flat_outputs import PlanningError, geometric_inputs, orientation
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.trajectory import Trajectory

ScalarFn = Callable[[float], float]


class RefSample(NamedTuple):
    """The reference at one instant: q_d = (x_d, y_d, theta_d), inputs (v_d, w_d) of (11.57), and (x_d', y_d')."""

    pose: Pose2D  # (x_d, y_d, theta_d), theta_d in (-pi, pi]
    v: float  # v_d [m/s], < 0 on a backward reference (k = 1)
    w: float  # w_d [rad/s]
    xdot_d: float  # x_d' [m/s]
    ydot_d: float  # y_d' [m/s]

    @property
    def x_d(self) -> float:
        return self.pose.x

    @property
    def y_d(self) -> float:
        return self.pose.y

    @property
    def theta_d(self) -> float:
        return self.pose.theta


class Reference(Protocol):
    """A desired trajectory of the unicycle, sampled at any time t >= 0."""

    def sample(self, t: float) -> RefSample: ...


def _check_k(k: int) -> int:
    if k not in (0, 1):
        raise PlanningError(f"k must be 0 (forward) or 1 (backward) in (11.58), got {k!r}")
    return k


def _check_finite(**values: float) -> None:
    bad = [name for name, value in values.items() if not math.isfinite(value)]
    if bad:
        raise PlanningError(f"reference parameters must be finite: {', '.join(bad)}")


@dataclass(frozen=True)
class AnalyticReference:
    """(x_d(t), y_d(t)) given by callables together with their first and second time derivatives; (11.58)-(11.60).

    At an instant where x_d' = y_d' = 0 the orientation (11.58) is undefined: it is then taken as the direction of
    (x_d'', y_d'') (+ k pi), the limit from the right of Atan2(y_d', x_d') for a reference that starts from rest, and
    v_d = w_d = 0 (as `geometric_inputs` returns there). k is fixed for the whole reference, so where the Cartesian
    motion reverses (a cusp) theta_d flips by pi while v_d keeps its sign; a reference that rests for a while, or
    reverses its Cartesian motion, is not persistent and neither controller of section 11.6.1 is meant for it.
    """

    x_d: ScalarFn
    y_d: ScalarFn
    xdot_d: ScalarFn
    ydot_d: ScalarFn
    xddot_d: ScalarFn
    yddot_d: ScalarFn
    k: int = 0

    def __post_init__(self) -> None:
        _check_k(self.k)

    def sample(self, t: float) -> RefSample:
        dx, dy = float(self.xdot_d(t)), float(self.ydot_d(t))
        ddx, ddy = float(self.xddot_d(t)), float(self.yddot_d(t))
        # (11.58); at a rest instant its limit from the right, the direction of (x_d'', y_d''). wrap_angle keeps it in
        # (-pi, pi]: Atan2(-y', -x') is -pi, not pi, for a tiny positive y' and x' < 0
        theta = float(orientation(ddx, ddy, self.k) if dx == 0.0 and dy == 0.0 else orientation(dx, dy, self.k))
        theta = wrap_angle(theta)
        v, w = geometric_inputs(dx, dy, ddx, ddy, self.k)  # (11.59), (11.60)
        return RefSample(Pose2D(float(self.x_d(t)), float(self.y_d(t)), theta), float(v), float(w), dx, dy)


def circle(center: tuple[float, float] = (0.0, 0.0), radius: float = 3.0, omega: float = 1.0 / 3.0,
           phase: float = 0.0, k: int = 0) -> AnalyticReference:
    """x_d = x_c + R cos(w t + phase), y_d = y_c + R sin(w t + phase) (Fig. 11.14: R = 3 m, w = 1/3 rad/s).

    v_d = +-R |w| and w_d = w are constant (counter-clockwise for w > 0, clockwise for w < 0).
    """
    _check_finite(x_c=center[0], y_c=center[1], radius=radius, omega=omega, phase=phase)
    if not (radius > 0.0 and omega != 0.0):
        raise PlanningError(f"a circle needs radius > 0 and omega != 0, got radius={radius}, omega={omega}")
    xc, yc, R, w = float(center[0]), float(center[1]), float(radius), float(omega)
    return AnalyticReference(
        lambda t: xc + R * math.cos(w * t + phase), lambda t: yc + R * math.sin(w * t + phase),
        lambda t: -R * w * math.sin(w * t + phase), lambda t: R * w * math.cos(w * t + phase),
        lambda t: -R * w * w * math.cos(w * t + phase), lambda t: -R * w * w * math.sin(w * t + phase),
        _check_k(k))


def eight(center: tuple[float, float] = (0.0, 0.0), r1: float = 3.0, r2: float = 3.0, omega: float = 1.0 / 15.0,
          k: int = 0) -> AnalyticReference:
    """x_d = x_c + R1 sin(2 w t), y_d = y_c + R2 sin(w t) (Fig. 11.15: R1 = R2 = 3 m, w = 1/15 rad/s).

    Persistent: x_d' and y_d' never vanish together (cos(w t) = 0 makes cos(2 w t) = -1); in fact
    |v_d| >= |w| min(2 R1, R2 / 2) > 0 (0.139 m/s for the chapter's values). v_d and w_d vary over time and come from
    (11.59), (11.60). Period 2 pi / |w|.
    """
    _check_finite(x_c=center[0], y_c=center[1], r1=r1, r2=r2, omega=omega)
    if not (r1 > 0.0 and r2 > 0.0 and omega != 0.0):
        raise PlanningError(f"a figure of eight needs r1, r2 > 0 and omega != 0, got r1={r1}, r2={r2}, omega={omega}")
    xc, yc, R1, R2, w = float(center[0]), float(center[1]), float(r1), float(r2), float(omega)
    return AnalyticReference(
        lambda t: xc + R1 * math.sin(2 * w * t), lambda t: yc + R2 * math.sin(w * t),
        lambda t: 2 * R1 * w * math.cos(2 * w * t), lambda t: R2 * w * math.cos(w * t),
        lambda t: -4 * R1 * w * w * math.sin(2 * w * t), lambda t: -R2 * w * w * math.sin(w * t),
        _check_k(k))


def line(start: tuple[float, float] = (0.0, 0.0), heading: float = 0.0, speed: float = 0.5,
         k: int = 0) -> AnalyticReference:
    """x_d = x_0 + speed t cos(heading), y_d = y_0 + speed t sin(heading): constant v_d = +-speed, w_d = 0.

    `heading` is the direction of the Cartesian motion; with k = 1 the robot backs along it (theta_d = heading + pi).
    """
    _check_finite(x_0=start[0], y_0=start[1], heading=heading, speed=speed)
    if not speed > 0.0:
        raise PlanningError(f"a line reference needs speed > 0 (the direction of motion is `heading`), got {speed}")
    x0, y0 = float(start[0]), float(start[1])
    vx, vy = speed * math.cos(heading), speed * math.sin(heading)
    return AnalyticReference(lambda t: x0 + vx * t, lambda t: y0 + vy * t, lambda t: vx, lambda t: vy,
                             lambda t: 0.0, lambda t: 0.0, _check_k(k))


@dataclass(frozen=True)
class SquareReference:
    """A square traced counter-clockwise at constant speed from `corner`, first side along `heading`; periodic.

    The sides are straight lines at constant speed: x_d', y_d' = speed (cos, sin) of the side's direction, theta_d is
    that direction (+ k pi, (11.58)), v_d = +-speed (11.59) and w_d = 0 (11.60). At a corner the Cartesian velocity
    turns by pi/2 instantly, so the trajectory is not differentiable there and not admissible for (11.57): theta_d
    jumps by pi/2 and the impulse of w_d is not represented (w_d = 0 everywhere). A corner instant belongs to the side
    that starts there (values are right-continuous). This reference is meant for the input/output linearization on
    point B (11.74)-(11.77), which uses only x_d, y_d and x_d', y_d' (as the chapter does for Figs. 11.16, 11.17: the
    contact point itself cannot follow the corners at constant speed); the state-tracking controllers (11.62)-(11.72)
    accept it too, with a transient after every corner.
    """

    speed: float
    side: float = 4.0
    corner: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    k: int = 0

    def __post_init__(self) -> None:
        _check_k(self.k)
        _check_finite(speed=self.speed, side=self.side, x_0=self.corner[0], y_0=self.corner[1], heading=self.heading)
        if not (self.speed > 0.0 and self.side > 0.0):
            raise PlanningError(f"a square needs side > 0 and speed > 0, got side={self.side}, speed={self.speed}")

    @property
    def period(self) -> float:
        return 4.0 * self.side / self.speed

    def sample(self, t: float) -> RefSample:
        travelled = math.fmod(self.speed * t, 4.0 * self.side)
        if travelled < 0.0:
            travelled += 4.0 * self.side
        index = min(int(travelled // self.side), 3)
        along = travelled - index * self.side
        x, y = self.corner
        for i in range(index):  # the corners already passed
            x += self.side * math.cos(self.heading + i * math.pi / 2)
            y += self.side * math.sin(self.heading + i * math.pi / 2)
        direction = self.heading + index * math.pi / 2
        c, s = math.cos(direction), math.sin(direction)
        theta = wrap_angle(direction + self.k * math.pi)
        return RefSample(Pose2D(x + along * c, y + along * s, theta), -self.speed if self.k else self.speed, 0.0,
                         self.speed * c, self.speed * s)


def square(speed: float, side: float = 4.0, corner: tuple[float, float] = (0.0, 0.0), heading: float = 0.0,
           k: int = 0) -> SquareReference:
    """The chapter's square (side 4 m, Figs. 11.16, 11.17) at constant `speed`; see `SquareReference`."""
    return SquareReference(float(speed), float(side), (float(corner[0]), float(corner[1])), float(heading), k)


@dataclass(frozen=True)
class SpinReference:
    """A rotation on the spot: x_d, y_d fixed, theta_d = theta_0 + w_d t, v_d = 0, constant w_d != 0.

    (11.57) holds (x_d' = y_d' = 0 = v_d cos(theta_d)); (11.58) cannot give theta_d here, so it is part of the
    reference. Persistent in the state q_d, not in the Cartesian trajectory: the nonlinear controller (11.71), (11.72)
    tracks it, the approximate linearization (11.69) cannot (k2 diverges at v_d = 0).
    """

    position: tuple[float, float]
    theta0: float
    omega: float

    def __post_init__(self) -> None:
        _check_finite(x_d=self.position[0], y_d=self.position[1], theta0=self.theta0, omega=self.omega)
        if self.omega == 0.0:
            raise PlanningError("a rotation on the spot needs omega != 0 (otherwise the reference is a rest pose)")

    def sample(self, t: float) -> RefSample:
        pose = Pose2D(float(self.position[0]), float(self.position[1]), wrap_angle(self.theta0 + self.omega * t))
        return RefSample(pose, 0.0, float(self.omega), 0.0, 0.0)


def spin(position: tuple[float, float] = (0.0, 0.0), theta0: float = 0.0, omega: float = 0.5) -> SpinReference:
    """A rotation on the spot at `position` (see `SpinReference`)."""
    return SpinReference((float(position[0]), float(position[1])), float(theta0), float(omega))


@dataclass(frozen=True)
class TrajectoryReference:
    """A planner's trajectory (`Plan.trajectory`, section 11.5) as a reference: pose, v, w linearly interpolated.

    The planner has already chosen the motion type (theta and the sign of v along the path, cusps included), so there
    is no k here. x_d' = v_d cos(theta_d), y_d' = v_d sin(theta_d) (11.57). Before the start and after the end the
    pose is held and v_d = w_d = 0 (the robot rests, as `Trajectory.twist` says). The timing law (section 11.5.4)
    moves at constant speed from the first sample to the last, so a cusp-free plan is persistent while it lasts and
    the approximate linearization can follow it over [t0, tf]; it refuses the rest after tf and the motion
    inversions at Reeds-Shepp cusps. The nonlinear controller tracks it while it moves (not once v_d = w_d = 0).
    """

    trajectory: Trajectory

    def sample(self, t: float) -> RefSample:
        pose = self.trajectory.pose(t)
        twist = self.trajectory.twist(t)
        return RefSample(pose, twist.v, twist.omega, twist.v * math.cos(pose.theta), twist.v * math.sin(pose.theta))


def from_trajectory(trajectory: Trajectory) -> TrajectoryReference:
    """Any planner output as a reference (see `TrajectoryReference`)."""
    return TrajectoryReference(trajectory)
