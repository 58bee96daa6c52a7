"""Posture regulation in polar coordinates, (11.80)-(11.82): the error of fig. 11.18, the law at gamma = 0, and
convergence with a forward final approach through the speed limiter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D
from stack.core.posture_regulation import PostureGains, PostureRegulator, polar_error, posture_control
from stack.core.speed_limiter import SpeedLimits, limit

DRIVE = DiffDrive(0.05, 0.30)
LIMITS = SpeedLimits(0.5, 2.0, 10.0)


def simulate(start: Pose2D, goal: Pose2D, t_end: float = 30.0, dt: float = 0.001, saturate: bool = True):
    reg = PostureRegulator(PostureGains(1.0, 2.5, 3.0), 1e-4, math.radians(0.05))
    pose, vs = start, []
    for _ in range(int(t_end / dt)):
        out = reg.update(pose, goal)
        tw = limit(out.twist, DRIVE, LIMITS)[0] if saturate else out.twist
        vs.append(tw.v)
        # RK4 of the unicycle (11.13) with the input held over the step
        def f(p, tw=tw):
            return np.array([tw.v * math.cos(p[2]), tw.v * math.sin(p[2]), tw.omega])
        p = np.array(pose)
        k1 = f(p); k2 = f(p + dt / 2 * k1); k3 = f(p + dt / 2 * k2); k4 = f(p + dt * k3)  # noqa: E702
        pose = Pose2D(*(p + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)))
    return pose, np.array(vs)


def test_polar_coordinates_of_fig_11_18():
    # robot at (-1, 0) facing +x, goal at the origin: rho = 1, pointing straight at it (gamma = 0), delta = 0
    e = polar_error(Pose2D(-1.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    assert e.rho == pytest.approx(1.0) and e.gamma == pytest.approx(0.0, abs=1e-12)
    # robot at (0, -1) facing +x: the goal is to its left, gamma = +pi/2
    e = polar_error(Pose2D(0.0, -1.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    assert e.gamma == pytest.approx(math.pi / 2)


def test_control_law_at_gamma_zero_uses_the_limit_of_sin_over_gamma():
    tw = posture_control(polar_error(Pose2D(-1.0, 0.0, 0.0), Pose2D(0, 0, 0)), PostureGains(1.0, 2.5, 3.0))
    assert math.isfinite(tw.omega) and tw.omega == pytest.approx(0.0, abs=1e-12) and tw.v == pytest.approx(1.0)


@pytest.mark.parametrize("start", [Pose2D(-2.0, 1.0, 0.0), Pose2D(1.0, 2.0, math.pi / 2), Pose2D(0.0, -1.5, math.pi)])
def test_posture_regulation_converges_and_approaches_forward(start):
    goal = Pose2D(0.5, 0.2, 0.3)
    pose, vs = simulate(start, goal)
    assert pose.distance_to(goal) < 0.01
    assert abs(math.remainder(pose.theta - goal.theta, 2 * math.pi)) < math.radians(1.0)
    moving = vs[np.abs(vs) > 1e-4]
    assert moving[-1] > 0  # the final approach is forward
    assert np.count_nonzero(np.diff(np.sign(moving)) != 0) <= 1  # at most one motion inversion
