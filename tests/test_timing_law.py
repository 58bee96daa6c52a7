"""Timing law (11.53)-(11.55): arc-length parameterisation and uniform scaling to velocity and wheel-speed bounds."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stack.core.cartesian_polynomial import plan_cubic
from stack.core.chained_planner import plan_chained
from stack.core.diff_drive import DiffDrive
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.timing_law import arc_length, arc_length_path, plan_trajectory, uniform_scaling
from stack.core.trajectory import GeometricPath

DRIVE = DiffDrive(wheel_radius=0.05, wheel_separation=0.30)
coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)
bound = st.floats(min_value=0.05, max_value=5.0, allow_nan=False)


def straight(n: int = 11, length: float = 2.0) -> GeometricPath:
    s = np.linspace(0.0, 1.0, n)
    return GeometricPath(s, length * s, 0 * s, 0 * s, np.full(n, length), 0 * s)


def check_timed(path: GeometricPath, timed, v_max, w_max, wheel_max=None, drive=None):
    """Every bound to 1e-9, one of them tight, the path preserved, v = v~ ds/dt (11.43), w = w~ ds/dt (11.44)."""
    traj = timed.trajectory
    assert traj.t[0] == 0.0 and traj.t[-1] == pytest.approx(timed.duration) and (np.diff(traj.t) > 0).all()
    av, aw = np.abs(traj.v), np.abs(traj.w)
    ratios = [av.max() / v_max, aw.max() / w_max]
    assert ratios[0] <= 1 + 1e-9 and ratios[1] <= 1 + 1e-9
    if wheel_max is not None:
        wheel = np.maximum(np.abs(traj.v + traj.w * drive.wheel_separation / 2),
                           np.abs(traj.v - traj.w * drive.wheel_separation / 2)) / drive.wheel_radius
        ratios.append(wheel.max() / wheel_max)
        assert ratios[2] <= 1 + 1e-9
    assert max(ratios) == pytest.approx(1.0, abs=1e-9)  # at least one bound tight
    assert ratios[("v", "w", "wheel").index(timed.tight)] == pytest.approx(1.0, abs=1e-9)
    # the path is preserved: the trajectory passes through the path's samples, in order
    idx = np.searchsorted(path.s, timed.s)
    np.testing.assert_array_equal(path.s[idx], timed.s)
    for a, b in ((traj.x, path.x), (traj.y, path.y), (traj.theta, path.theta)):
        np.testing.assert_array_equal(a, b[idx])
    # (11.43), (11.44)
    np.testing.assert_allclose(traj.v, path.v[idx] * timed.s_dot, rtol=1e-12, atol=1e-12 * v_max)
    np.testing.assert_allclose(traj.w, path.w[idx] * timed.s_dot, rtol=1e-12, atol=1e-12 * w_max)
    # the timing law s(t): dt = ds / s' (trapezoid) where the robot does not rest
    moving = timed.s_dot > 0
    both = moving[1:] & moving[:-1]
    dt = 0.5 * (1 / timed.s_dot[1:][both] + 1 / timed.s_dot[:-1][both]) * np.diff(timed.s)[both]
    np.testing.assert_allclose(np.diff(traj.t)[both], dt, rtol=1e-9, atol=1e-12 * timed.duration)
    # start and goal poses after sampling, and the twist at any t within the bounds
    for pose, ref in ((traj.pose(0.0), path.start), (traj.pose(timed.duration), path.end)):
        assert pose.distance_to(ref) < 1e-6 and abs(wrap_angle(pose.theta - ref.theta)) < 1e-6
    for t in np.linspace(0.0, timed.duration, 97):
        tw = traj.twist(float(t))
        assert abs(tw.v) <= v_max * (1 + 1e-9) and abs(tw.omega) <= w_max * (1 + 1e-9)


def test_uniform_scaling_of_a_straight_line_by_hand_11_54():
    # x = 2 s, v~ = 2 m per unit s; v_max = 0.5 m/s: T = 2 / 0.5 = 4 s, v = v~ (ds/dtau) / T = 2 * 1 / 4 = 0.5
    path = straight()
    timed = uniform_scaling(path, 0.5, 1.0)
    assert timed.duration == pytest.approx(4.0) and timed.scale == pytest.approx(4.0) and timed.tight == "v"
    np.testing.assert_allclose(timed.trajectory.v, 0.5)
    np.testing.assert_allclose(timed.trajectory.t, 4.0 * path.s)
    check_timed(path, timed, 0.5, 1.0)
    # wheel bound 4 rad/s with r = 0.05 m: |v| <= 0.2 m/s is tighter, T = 10 s (11.14)
    timed = uniform_scaling(path, 0.5, 1.0, wheel_max=4.0, drive=DRIVE)
    assert timed.duration == pytest.approx(10.0) and timed.tight == "wheel"
    check_timed(path, timed, 0.5, 1.0, 4.0, DRIVE)


def test_arc_length_of_a_straight_line_and_of_a_rotation():
    np.testing.assert_allclose(arc_length(straight(), 1.0), 2.0 * np.linspace(0.0, 1.0, 11))
    spot = plan_chained(Pose2D(1.0, 1.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2)).geometric(21)  # (11.52): on the spot
    np.testing.assert_allclose(arc_length(spot, 0.25), 0.25 * math.pi / 2 * spot.s)
    unit = arc_length_path(spot, 0.25)
    np.testing.assert_allclose(np.hypot(unit.v, 0.25 * unit.w), 1.0)


def test_rotation_on_the_spot_is_timed_by_w_max():
    """Fig. 11.10 right, q_i = (1, 1, 0) to q_f = (1, 1, pi/2) by (11.52): plain arc length would not advance;
    the combined one does, and the turn takes (pi/2) / w_max at |w| = w_max."""
    spot = plan_chained(Pose2D(1.0, 1.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2)).geometric(51)
    timed = plan_trajectory(spot, 0.5, 2.0, wheel_max=50.0, drive=DRIVE)
    assert timed.tight == "w" and timed.duration == pytest.approx(math.pi / 4)
    np.testing.assert_allclose(timed.trajectory.w, 2.0)
    np.testing.assert_allclose(timed.trajectory.v, 0.0, atol=1e-12)
    check_timed(spot, timed, 0.5, 2.0, 50.0, DRIVE)


def test_arc_length_law_moves_at_constant_speed_on_straight_runs():
    """q_i = (0, 0, 0) to q_f = (3, 0, 0), k = 1: a straight cubic with v~ varying along s; in time, |v| = v_max."""
    path = plan_cubic(Pose2D(0.0, 0.0, 0.0), Pose2D(3.0, 0.0, 0.0), 1.0).geometric()
    assert np.ptp(path.v) > 1.0
    timed = plan_trajectory(path, 0.4, 1.0)
    np.testing.assert_allclose(timed.trajectory.v, 0.4, rtol=1e-12)
    assert timed.duration == pytest.approx(path.length() / 0.4, rel=1e-12)  # trapezoid arc length
    assert timed.duration == pytest.approx(3.0 / 0.4, rel=1e-4)
    check_timed(path, timed, 0.4, 1.0)


def test_cusps_and_stops_are_passed():
    """Two cusps of the cubic q_i = (0, 0, 0) to (1, 0, 0) with k = 5 (v~ = w~ = 0 there: passed at rest), and the
    cusp of the chained plan q_i = (0, 0, 0) to (-1, 2, pi/2) (v~ = 0, w~ != 0: the robot turns on the spot)."""
    cubic = plan_cubic(Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 0.0, 0.0), 5.0).geometric()
    timed = plan_trajectory(cubic, 0.5, 1.5, wheel_max=12.0, drive=DRIVE)
    check_timed(cubic, timed, 0.5, 1.5, 12.0, DRIVE)
    assert np.count_nonzero(timed.s_dot == 0) == 2
    signs = np.sign(timed.trajectory.v[timed.trajectory.v != 0])
    assert np.count_nonzero(np.diff(signs)) == 2
    chained = plan_chained(Pose2D(0.0, 0.0, 0.0), Pose2D(-1.0, 2.0, math.pi / 2)).geometric()
    check_timed(chained, plan_trajectory(chained, 0.5, 1.5, wheel_max=12.0, drive=DRIVE), 0.5, 1.5, 12.0, DRIVE)


@settings(deadline=None)
@given(poses, poses, bound, bound, st.one_of(st.none(), st.floats(1.0, 40.0)), st.sampled_from(["cubic", "chained"]),
       st.booleans())
def test_timing_law_respects_every_bound_for_random_poses(start, goal, v_max, w_max, wheel_max, planner, arc):
    if planner == "cubic":
        try:
            path = plan_cubic(start, goal, 3.0).geometric()
        except PlanningError:
            return
    else:
        assume(abs(wrap_angle(goal.theta - start.theta)) > 1e-3 or start.distance_to(goal) > 1e-3)
        path = plan_chained(start, goal, singular="full_turn").geometric()
    drive = DRIVE if wheel_max is not None else None
    if arc:
        timed = plan_trajectory(path, v_max, w_max, wheel_max=wheel_max, drive=drive)
    else:
        timed = uniform_scaling(path, v_max, w_max, wheel_max=wheel_max, drive=drive)
        assert timed.scale == pytest.approx(timed.duration)  # s in [0, 1]
    check_timed(path, timed, v_max, w_max, wheel_max, drive)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, None])
def test_infeasible_bounds_are_refused(bad):
    path = straight()
    for kwargs in ({"v_max": bad, "w_max": 1.0}, {"v_max": 1.0, "w_max": bad}):
        with pytest.raises(PlanningError, match="must be"):
            plan_trajectory(path, **kwargs)
        with pytest.raises(ValueError, match="must be"):
            uniform_scaling(path, **kwargs)
    if bad is not None:
        with pytest.raises(PlanningError, match="wheel_max must be"):
            plan_trajectory(path, 1.0, 1.0, wheel_max=bad, drive=DRIVE)
        with pytest.raises(PlanningError, match="rotation_radius must be"):
            plan_trajectory(path, 1.0, 1.0, rotation_radius=bad)
        with pytest.raises(PlanningError, match="wheel radius must be"):
            plan_trajectory(path, 1.0, 1.0, wheel_max=1.0, drive=DiffDrive(bad, 0.3))


def test_incomplete_wheel_bound_and_empty_paths_are_refused():
    path = straight()
    with pytest.raises(PlanningError, match="both wheel_max and the drive"):
        plan_trajectory(path, 1.0, 1.0, wheel_max=5.0)
    with pytest.raises(PlanningError, match="both wheel_max and the drive"):
        uniform_scaling(path, 1.0, 1.0, drive=DRIVE)
    s = np.linspace(0.0, 1.0, 5)
    still = GeometricPath(s, 0 * s, 0 * s, 0 * s, 0 * s, 0 * s)
    with pytest.raises(PlanningError, match="neither moves nor turns"):
        plan_trajectory(still, 1.0, 1.0)
    with pytest.raises(PlanningError, match="neither moves nor turns"):
        uniform_scaling(still, 1.0, 1.0)
    with pytest.raises(PlanningError, match="non-finite"):
        plan_trajectory(GeometricPath(s, s * np.nan, s, s, s, s), 1.0, 1.0)
    with pytest.raises(PlanningError, match="increasing"):
        plan_trajectory(GeometricPath(s[::-1], s, s, s, s, s), 1.0, 1.0)
