"""Posture regulation (11.80)-(11.82), speed limiting that keeps curvature, and the cubic Cartesian planner."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.control import ControlCore, Planned, Tick
from stack.core.cartesian_polynomial import PlanningError, plan_cubic
from stack.core.diff_drive import DiffDrive
from stack.core.geometry import Pose2D, Twist2D
from stack.core.posture_regulation import PostureGains, PostureRegulator, polar_error, posture_control
from stack.core.reference import from_trajectory
from stack.core.speed_limiter import SpeedLimits, limit
from stack.core.trajectory import Trajectory
from trundle import msgs
from trundle.config import load_config
from trundle.fast_cdr import PlanarOdometry
from trundle.transport import Counter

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


@given(st.floats(-5, 5), st.floats(-10, 10))
def test_limiter_keeps_curvature_and_bounds(v, omega):
    tw, wheels, scale = limit(Twist2D(v, omega), DRIVE, LIMITS)
    assert abs(tw.v) <= LIMITS.v_max + 1e-12 and abs(tw.omega) <= LIMITS.omega_max + 1e-12
    assert max(abs(wheels.left), abs(wheels.right)) <= LIMITS.wheel_max + 1e-9
    assert 0 < scale <= 1
    assert tw.v == pytest.approx(v * scale) and tw.omega == pytest.approx(omega * scale)
    back = DRIVE.twist(wheels)
    assert back.v == pytest.approx(tw.v, abs=1e-9) and back.omega == pytest.approx(tw.omega, abs=1e-9)


@given(st.floats(allow_nan=False, allow_infinity=False), st.floats(allow_nan=False, allow_infinity=False))
def test_limiter_bounds_every_finite_twist_and_keeps_its_signs(v, omega):
    """The whole finite range, 1e308 included: finite, within every bound, never reversing a component."""
    tw, wheels, scale = limit(Twist2D(v, omega), DRIVE, LIMITS)
    assert all(math.isfinite(x) for x in (*tw, *wheels, scale))
    assert abs(tw.v) <= LIMITS.v_max * (1 + 1e-12) and abs(tw.omega) <= LIMITS.omega_max * (1 + 1e-12)
    assert max(abs(wheels.left), abs(wheels.right)) <= LIMITS.wheel_max * (1 + 1e-9)
    assert 0 <= scale <= 1
    assert tw.v * v >= 0 and tw.omega * omega >= 0  # scaled, never flipped
    if abs(v) > 1.0 and abs(omega) > 1.0:  # both well above the limits' resolution: the curvature is kept
        assert tw.omega / tw.v == pytest.approx(omega / v, rel=1e-9)


def test_limiter_turns_nan_into_zero():
    tw, wheels, scale = limit(Twist2D(math.nan, 1.0), DRIVE, LIMITS)
    assert tw == Twist2D(0.0, 0.0) and wheels == (0.0, 0.0) and scale == 0.0


@pytest.mark.parametrize("k", [5.0, 3.0, -5.0])
def test_cubic_path_hits_boundary_poses_and_is_admissible(k):
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, math.pi / 2)
    path = plan_cubic(start, goal, k)
    x, y = path.position(np.array([0.0, 1.0]))
    assert (x[0], y[0], x[1], y[1]) == pytest.approx((0.0, 0.0, 2.0, 1.0), abs=1e-12)
    th = path.orientation(np.array([0.0, 1.0]))
    assert math.remainder(th[0] - start.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(th[1] - goal.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    v, _ = path.geometric_inputs(np.array([0.0, 1.0]))
    assert v == pytest.approx([k, k])  # v~(0) = k_i, v~(1) = k_f (section 11.5.3)
    # nonholonomic constraint x' sin(theta) - y' cos(theta) = 0 along the path (11.40)
    s = np.linspace(0, 1, 501)
    dx, dy, _, _ = path.derivatives(s)
    theta = path.orientation(s)
    assert np.max(np.abs(dx * np.sin(theta) - dy * np.cos(theta))) < 1e-9


def test_cubic_path_refuses_mixed_signs():
    with pytest.raises(PlanningError, match="same sign"):
        plan_cubic(Pose2D(0, 0, 0), Pose2D(1, 1, 0), 2.0, -2.0)
    with pytest.raises(PlanningError, match="non-finite"):
        plan_cubic(Pose2D(0, 0, 0), Pose2D(math.nan, 1, 0), 2.0)


FINITE = st.floats(allow_nan=False, allow_infinity=False)


@given(st.sampled_from(["posture", "cartesian", "nonlinear", "approx_linearization", "io_linearization"]),
       FINITE, FINITE, FINITE, FINITE, FINITE, FINITE)
def test_a_control_tick_on_any_finite_input_commands_finite_bounded_wheel_speeds(name, x, y, th, gx, gy, gth):
    """The whole finite float range, 1e308 included, as pose, goal and trajectory: never an exception, never NaN."""
    cfg = load_config(None, [f"control.controller={name}"])
    core = ControlCore(cfg, Counter())
    odom = PlanarOdometry.from_msg(msgs.odometry(1000.0, "odom", "base_link", x, y, th, 0.0, 0.0))
    goal = msgs.pose_stamped(1000.0, "odom", gx, gy, gth)
    traj = Trajectory(np.array([0.0, 1.0]), np.array([gx, gx]), np.array([gy, gy]), np.array([gth, gth]),
                      np.array([x, x]), np.array([y, y]))  # v_d, w_d anything finite too
    planned = Planned(999_000_000_000, 999.0, from_trajectory(traj))
    out = core.step(Tick(1000.0, odom, True, planned, goal))
    left, right = out.wheels
    assert math.isfinite(left) and math.isfinite(right)
    assert max(abs(left), abs(right)) <= cfg.robot.max_wheel_speed * (1 + 1e-9)
