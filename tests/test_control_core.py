"""ControlCore, the pure step of the control process, in-process (Tick -> Output): on any finite input, from every
controller, finite wheel speeds within the limits; staleness, waiting, tracking at the odometry stamp, regulation to
a goal, and the limiter keeping the curvature."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stack.control import ControlCore, Planned, Tick
from stack.core.controllers import make_controller
from stack.core.geometry import Pose2D
from stack.core.reference import from_trajectory
from stack.core.trajectory import Trajectory
from trundle import msgs
from trundle.config import load_config
from trundle.fast_cdr import PlanarOdometry
from trundle.transport import Counter

FINITE = st.floats(allow_nan=False, allow_infinity=False)


@given(st.sampled_from(["posture", "cartesian", "nonlinear", "approx_linearization", "io_linearization"]),
       FINITE, FINITE, FINITE, FINITE, FINITE, FINITE)
def test_a_control_tick_on_any_finite_input_commands_finite_bounded_wheel_speeds(name, x, y, th, gx, gy, gth):
    """The whole finite float range, 1e308 included, as pose, goal and trajectory: never an exception, never NaN."""
    cfg = load_config(None, [f"control.controller={name}"])
    core = ControlCore(cfg, Counter())
    odom = odom_at(1000.0, x, y, th)
    goal = msgs.pose_stamped(1000.0, "odom", gx, gy, gth)
    traj = Trajectory(np.array([0.0, 1.0]), np.array([gx, gx]), np.array([gy, gy]), np.array([gth, gth]),
                      np.array([x, x]), np.array([y, y]))  # v_d, w_d anything finite too
    planned = Planned(999_000_000_000, 999.0, from_trajectory(traj))
    out = core.step(Tick(1000.0, odom, True, planned, goal))
    left, right = out.wheels
    assert math.isfinite(left) and math.isfinite(right)
    assert max(abs(left), abs(right)) <= cfg.robot.max_wheel_speed * (1 + 1e-9)


# ---- one tick in-process: Tick -> Output, as the process and resim run it ----------------------------------------
T0 = 1_700_000_000.0  # an epoch-sized odometry stamp [s]


def odom_at(stamp: float, x: float, y: float, theta: float) -> PlanarOdometry:
    return PlanarOdometry.from_msg(msgs.odometry(stamp, "odom", "base_link", x, y, theta, 0.0, 0.0))


def core_for(controller: str, *overrides: str) -> tuple[ControlCore, Counter]:
    counters = Counter()
    return ControlCore(load_config(None, [f"control.controller={controller}", *overrides]), counters), counters


def arc(v: float = 0.2, w: float = 0.3, duration: float = 4.0) -> Planned:
    """A circular arc at (v, w) from the origin, starting at T0: q_d(t) of the unicycle (11.13) in closed form."""
    t = np.linspace(0.0, duration, 401)
    th = w * t
    traj = Trajectory(t, (v / w) * np.sin(th), (v / w) * (1 - np.cos(th)), th, np.full_like(t, v), np.full_like(t, w))
    return Planned(int(T0 * 1e9), T0, from_trajectory(traj))


def test_without_odometry_or_with_stale_odometry_the_wheels_are_commanded_zero() -> None:
    core, _ = core_for("nonlinear")
    out = core.step(Tick(T0, None, False, arc(), None))
    assert (out.state, out.wheels.left, out.wheels.right) == ("waiting_for_odometry", 0.0, 0.0)
    stale = core.step(Tick(T0 + 5.0, odom_at(T0 + 1.0, 0.0, 0.0, 0.0), False, arc(), None))
    assert (stale.state, stale.wheels.left, stale.wheels.right) == ("stale_odometry", 0.0, 0.0)
    assert stale.stamp == T0 + 5.0  # the tick's own time: no odometry was acted on
    assert stale.used == {"odom_stamp": "", "trajectory_stamp": "", "goal_stamp": ""}


def test_a_tracker_samples_the_trajectory_at_the_odometry_stamp_and_commands_what_the_pure_controller_does() -> None:
    """Off the reference, 1.3 s into the arc: the command is the pure nonlinear law (11.71)(11.72) on the sample
    at the odometry stamp minus t0, and every message of the tick carries the odometry's stamp."""
    core, _ = core_for("nonlinear")
    planned = arc()
    odom = odom_at(T0 + 1.3, 0.2, 0.1, 0.25)
    out = core.step(Tick(odom.stamp, odom, True, planned, None))
    sample = planned.sample(odom.stamp)
    pure = make_controller("nonlinear").update(Pose2D(odom.x, odom.y, odom.theta), sample, None)
    assert out.state == "tracking" and out.reference == sample
    assert out.command == pure
    assert out.used == {"odom_stamp": str(odom.stamp_ns), "trajectory_stamp": str(planned.start_ns), "goal_stamp": ""}
    cmd_vel, wheels, status, reference = (msgs.decode(m, t) for m, t in zip(
        core.messages(out), (msgs.TWIST_STAMPED, msgs.JOINT_STATE, msgs.DIAGNOSTIC_ARRAY, msgs.ODOMETRY), strict=True))
    for m in (cmd_vel, wheels, status, reference):
        assert abs(msgs.to_nanoseconds(m.header.stamp) - odom.stamp_ns) < 1000  # the float stamp's rounding, < 1 us
    assert list(wheels.velocity) == [out.wheels.left, out.wheels.right]
    assert (cmd_vel.twist.linear.x, cmd_vel.twist.angular.z) == (out.twist.v, out.twist.omega)
    assert msgs.pose_xytheta(reference.pose.pose) == pytest.approx(sample.pose, abs=1e-12)


def test_on_the_reference_a_tracker_commands_the_feedforward_inputs() -> None:
    """Zero tracking error: (11.71)(11.72) reduce to v = v_d, omega = w_d."""
    core, _ = core_for("nonlinear")
    planned = arc(v=0.2, w=0.3)
    s = planned.sample(T0 + 2.0)
    odom = odom_at(T0 + 2.0, *s.pose)
    out = core.step(Tick(odom.stamp, odom, True, planned, None))
    assert out.twist.v == pytest.approx(0.2, abs=1e-9) and out.twist.omega == pytest.approx(0.3, abs=1e-9)
    assert out.scale == 1.0


def test_a_tracker_with_no_trajectory_waits_and_commands_zero() -> None:
    core, _ = core_for("io_linearization")
    odom = odom_at(T0, 0.0, 0.0, 0.0)
    out = core.step(Tick(odom.stamp, odom, True, None, None))
    assert (out.state, out.wheels.left, out.wheels.right) == ("waiting_for_trajectory", 0.0, 0.0)


def test_a_regulator_drives_towards_its_goal_and_stops_on_it() -> None:
    """Posture regulation (11.80)-(11.82) to a goal 1 m ahead: forward and straight; at the goal: arrived, zero."""
    core, _ = core_for("posture")
    goal = msgs.pose_stamped(T0, "odom", 1.0, 0.0, 0.0)
    start = core.step(Tick(T0, odom_at(T0, 0.0, 0.0, 0.0), True, None, goal))
    assert start.state == "regulating" and start.twist.v > 0 and start.twist.omega == pytest.approx(0.0, abs=1e-12)
    assert start.used["goal_stamp"] == str(msgs.to_nanoseconds(goal.header.stamp))
    there = core.step(Tick(T0 + 5.0, odom_at(T0 + 5.0, 1.0, 0.0, 0.0), True, None, goal))
    assert (there.state, there.wheels.left, there.wheels.right) == ("arrived", 0.0, 0.0)


def test_a_command_beyond_the_limits_is_scaled_down_keeping_its_curvature() -> None:
    """A goal 50 m away asks for more than robot.max_linear_speed: the limiter scales v and omega together, so the
    path's curvature omega / v is the one the controller asked for."""
    core, _ = core_for("posture")
    goal = msgs.pose_stamped(T0, "odom", 40.0, 30.0, 0.0)
    out = core.step(Tick(T0, odom_at(T0, 0.0, 0.0, 0.3), True, None, goal))
    asked = out.command.twist
    robot = load_config(None, []).robot
    assert 0.0 < out.scale < 1.0
    assert abs(out.twist.v) <= robot.max_linear_speed * (1 + 1e-12)
    assert max(abs(out.wheels.left), abs(out.wheels.right)) <= robot.max_wheel_speed * (1 + 1e-12)
    assert out.twist.omega / out.twist.v == pytest.approx(asked.omega / asked.v, rel=1e-12)
