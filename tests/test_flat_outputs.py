"""Flat outputs (11.45)-(11.47) of the unicycle, and the cubic Cartesian planner built on them (Figs. 11.5-11.7)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stack.core import cartesian_polynomial
from stack.core.cartesian_polynomial import plan_cubic
from stack.core.flat_outputs import PlanningError, flat_path, geometric_inputs, orientation
from stack.core.geometry import Pose2D, wrap_angle

coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
gain = st.floats(min_value=0.5, max_value=20.0, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)


def angle_error(a: float, b: float) -> float:
    return abs(wrap_angle(a - b))


def polynomial(coefficients, s):
    """p(s), p'(s), p''(s), p'''(s) of a polynomial with the given coefficients (highest power first)."""
    p = np.poly1d(coefficients)
    return tuple(p.deriv(m)(s) if m else p(s) for m in range(4))


def check_flat_outputs(path, dx, dy, ddx, ddy, k, infer_cusps=True):
    """(11.45)-(11.47), (11.42) and the rolling constraint (11.40) at every moving sample of a flat_path result."""
    speed = np.hypot(dx, dy)
    moving = speed > 1e-9 * speed.max()
    phi = np.arctan2(dy, dx)
    # (11.45) up to the motion type: theta = Atan2(y', x') + k pi, k flipping only at cusps
    offset = (path.theta - phi)[moving] / math.pi
    assert np.max(np.abs(offset - np.round(offset))) < 1e-9
    assert angle_error(path.theta[0], float(orientation(dx[:1], dy[:1], k)[0])) < 1e-12 or not moving[0]
    # (11.46): |v~| = sqrt(x'^2 + y'^2), and (11.42): x' = v~ cos(theta), y' = v~ sin(theta)
    np.testing.assert_allclose(np.abs(path.v[moving]), speed[moving], rtol=1e-12)
    scale = speed.max()
    assert np.max(np.abs(path.v * np.cos(path.theta) - dx)) < 1e-9 * scale
    assert np.max(np.abs(path.v * np.sin(path.theta) - dy)) < 1e-9 * scale
    # (11.40): x' sin(theta) - y' cos(theta) = 0
    assert np.max(np.abs(dx * np.sin(path.theta) - dy * np.cos(path.theta))) < 1e-9 * scale
    # (11.47)
    w = (ddy * dx - ddx * dy)[moving] / speed[moving] ** 2
    np.testing.assert_allclose(path.w[moving], w, rtol=1e-9, atol=1e-12)
    # continuity: theta moves by the integral of (11.47) (trapezoid), up to less than pi/2 when cusps are inferred
    # (never a jump of pi), less than pi when only stationary samples can be cusps (a turn faster than the sampling
    # resolves is then still taken from (11.45))
    predicted = 0.5 * (path.w[1:] + path.w[:-1]) * np.diff(path.s)
    assert np.max(np.abs(np.diff(path.theta) - predicted)) <= (math.pi / 2 if infer_cusps else math.pi) + 1e-12


def test_circle_by_hand_11_45_to_11_47():
    # x = R cos(2 pi s), y = R sin(2 pi s), R = 2: theta = 2 pi s + pi/2, v~ = 2 pi R, w~ = 2 pi (counter-clockwise)
    s = np.linspace(0.0, 1.0, 101)
    c, sn, R, a = np.cos(2 * np.pi * s), np.sin(2 * np.pi * s), 2.0, 2 * np.pi
    args = (s, R * c, R * sn, -R * a * sn, R * a * c, -R * a * a * c, -R * a * a * sn)
    path = flat_path(*args)
    np.testing.assert_allclose(path.theta, 2 * np.pi * s + np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(path.v, a * R, rtol=1e-12)
    np.testing.assert_allclose(path.w, a, rtol=1e-12)
    # backward (k = 1): the robot faces the other way, v~ < 0, the same w~
    back = flat_path(*args, k=1)
    np.testing.assert_allclose(back.theta, 2 * np.pi * s - np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(back.v, -a * R, rtol=1e-12)
    np.testing.assert_allclose(back.w, a, rtol=1e-12)
    assert -np.pi < back.theta[0] <= np.pi


def test_pointwise_formulas_11_45_to_11_47():
    dx, dy, ddx, ddy = np.array([1.0, 0.0, -2.0]), np.array([1.0, 3.0, 0.0]), np.array([0.5, 1.0, 0.0]), \
        np.array([0.0, 0.0, 4.0])
    np.testing.assert_allclose(orientation(dx, dy), [np.pi / 4, np.pi / 2, np.pi])
    np.testing.assert_allclose(orientation(dx, dy, 1), [-3 * np.pi / 4, -np.pi / 2, 0.0])
    v, w = geometric_inputs(dx, dy, ddx, ddy)
    np.testing.assert_allclose(v, [math.sqrt(2), 3.0, 2.0])
    np.testing.assert_allclose(w, [(0 * 1 - 0.5 * 1) / 2, (0 - 1.0 * 3) / 9, (4 * -2 - 0) / 4])
    assert orientation([-1.0], [-0.0])[0] == np.pi  # the range is (-pi, pi]: -0.0 never gives -pi
    with pytest.raises(PlanningError, match="k must be"):
        orientation(dx, dy, 2)


@settings(deadline=None)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=8, max_size=8), st.sampled_from([0, 1]),
       st.sampled_from([41, 200]))
def test_flat_outputs_of_random_polynomial_paths_11_45_to_11_47(coefficients, k, n):
    # x(s), y(s) random quartics on s in [0, 1]
    s = np.linspace(0.0, 1.0, n)
    x, dx, ddx, dddx = polynomial([*coefficients[:4], 0.0], s)
    y, dy, ddy, dddy = polynomial([*coefficients[4:], 0.0], s)
    assume(np.hypot(dx, dy).max() > 1e-6)
    path = flat_path(s, x, y, dx, dy, ddx, ddy, k, dddx=dddx, dddy=dddy)
    check_flat_outputs(path, dx, dy, ddx, ddy, k)
    np.testing.assert_array_equal(path.x, x)
    np.testing.assert_array_equal(path.y, y)


@pytest.mark.parametrize("n", [101, 100])  # the cusp at s = 1/2 is a sample (101) or falls between two (100)
@pytest.mark.parametrize("k", [0, 1])
def test_cusp_keeps_orientation_continuous_and_flips_v(n, k):
    # semicubical cusp x = (s - 1/2)^2, y = (s - 1/2)^3: the direction of motion reverses at s = 1/2, where
    # x' = y' = 0; (11.45) alone would jump by pi there, by continuity theta = pi + atan(3 (s - 1/2) / 2) (k = 0)
    s = np.linspace(0.0, 1.0, n)
    t = s - 0.5
    args = (s, t**2, t**3, 2 * t, 3 * t**2, np.full_like(s, 2.0), 6 * t)
    path = flat_path(*args, k, dddx=np.zeros_like(s), dddy=np.full_like(s, 6.0))
    check_flat_outputs(path, *args[3:], k)
    expected = np.pi + np.arctan(1.5 * t) + (np.pi if k else 0.0)
    expected -= 2 * np.pi * round(float(expected[0] - path.theta[0]) / (2 * np.pi))
    np.testing.assert_allclose(path.theta, expected, atol=1e-9)
    before, after = path.v[s < 0.5 - 1e-12], path.v[s > 0.5 + 1e-12]
    sign = -1.0 if k else 1.0
    assert (sign * before > 0).all() and (sign * after < 0).all()  # v~ changes sign instead
    if n % 2:  # the cusp sample: v~ = 0, theta the limit from the left, w~ its limit 1.5
        mid = n // 2
        assert path.v[mid] == 0.0
        assert angle_error(path.theta[mid], np.pi + (np.pi if k else 0.0)) < 1e-12
        assert path.w[mid] == pytest.approx(1.5, rel=1e-12)
        # without third derivatives w~ at the cusp is the one on its left
        assert flat_path(*args, k).w[mid] == path.w[mid - 1]


def test_stop_without_reversal_is_not_a_cusp():
    # x = (s - 1/2)^3, y = 0: the robot stops at s = 1/2 and goes on forward (x' >= 0): no flip of v~ or theta
    s = np.linspace(0.0, 1.0, 101)
    t = s - 0.5
    path = flat_path(s, t**3, 0 * s, 3 * t**2, 0 * s, 6 * t, 0 * s)
    np.testing.assert_array_equal(path.theta, 0.0)
    assert (path.v >= 0).all() and path.v[50] == 0.0


def test_point_and_bad_samples_are_refused():
    s = np.linspace(0.0, 1.0, 11)
    zero = np.zeros_like(s)
    with pytest.raises(PlanningError, match="degenerates to a point"):
        flat_path(s, zero + 1.0, zero + 2.0, zero, zero, zero, zero)
    with pytest.raises(PlanningError, match="finite"):
        flat_path(s, zero, zero, zero + np.nan, zero, zero, zero)
    with pytest.raises(PlanningError, match="increasing"):
        flat_path(s[::-1], zero, zero, zero + 1.0, zero, zero, zero)
    with pytest.raises(PlanningError, match="equal length"):
        flat_path(s, zero[:-1], zero, zero + 1.0, zero, zero, zero)
    with pytest.raises(PlanningError, match="k must be"):
        flat_path(s, zero, zero, zero + 1.0, zero, zero, zero, k=-1)
    assert issubclass(PlanningError, ValueError) and cartesian_polynomial.PlanningError is PlanningError


# --- the cubic Cartesian planner (section 11.5.3) through the flat outputs -------------------------------------------

def check_cubic(start: Pose2D, goal: Pose2D, k_i: float, k_f: float, n: int = 201):
    plan = plan_cubic(start, goal, k_i, k_f)
    path = plan.geometric(n)
    # boundary poses, analytically at s = 0 and s = 1 and as sampled, to 1e-9
    x, y = plan.position(np.array([0.0, 1.0]))
    assert np.allclose([x[0], y[0], x[1], y[1]], [start.x, start.y, goal.x, goal.y], rtol=0, atol=1e-9)
    for pose, ref in ((path.start, start), (path.end, goal)):
        assert pose.distance_to(ref) < 1e-9 and angle_error(pose.theta, ref.theta) < 1e-9
    assert path.v[0] == pytest.approx(k_i, rel=1e-12) and path.v[-1] == pytest.approx(k_f, rel=1e-12)
    dx, dy, ddx, ddy = plan.derivatives(path.s)
    check_flat_outputs(path, dx, dy, ddx, ddy, 1 if k_i < 0 else 0, infer_cusps=False)
    return plan, path


@settings(deadline=None)
@given(poses, poses, gain, gain, st.sampled_from([1.0, -1.0]))
def test_cubic_planner_hits_poses_and_is_admissible_for_random_poses(start, goal, k_i, k_f, sign):
    try:
        check_cubic(start, goal, sign * k_i, sign * k_f)
    except PlanningError as exc:  # only the rare odd motion inversion is refused
        assert "reverses its direction of motion" in str(exc)


def cusp_count(path) -> int:
    signs = np.sign(path.v[path.v != 0.0])
    return int(np.count_nonzero(np.diff(signs)))


def test_fig_11_5_two_parking_manoeuvres_k_5():
    """Fig. 11.5, poses chosen here: q_i = (0, 0, 0) to q_f = (2, 2, pi/2) (forward into a bay on the left) and
    to q_f = (-1, 2, pi/2) (a bay behind on the left); k = 5: forward, no motion inversion."""
    for goal in (Pose2D(2.0, 2.0, math.pi / 2), Pose2D(-1.0, 2.0, math.pi / 2)):
        _, path = check_cubic(Pose2D(0.0, 0.0, 0.0), goal, 5.0, 5.0)
        assert (path.v > 0).all()


def test_backward_motion_for_negative_k():
    """q_i = (0, 0, 0) to q_f = (2, 2, pi/2) with k = -5: backward all the way, another path than with k = 5."""
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 2.0, math.pi / 2)
    _, back = check_cubic(start, goal, -5.0, -5.0)
    _, forward = check_cubic(start, goal, 5.0, 5.0)
    assert (back.v < 0).all()
    assert np.max(np.hypot(back.x - forward.x, back.y - forward.y)) > 1.0


@pytest.mark.parametrize(("k_i", "k_f"), [(2.0, 8.0), (8.0, 2.0), (-1.0, -6.0)])
def test_different_k_i_and_k_f(k_i, k_f):
    """q_i = (0, 0, 0) to q_f = (2, 2, pi/2): v~(0) = k_i and v~(1) = k_f also for k_i != k_f."""
    check_cubic(Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 2.0, math.pi / 2), k_i, k_f)


def test_fig_11_6_parallel_parking_k_10_and_20():
    """Fig. 11.6: q_i = (0, 0, 0) to q_f = (0, 1, 0), a pure displacement orthogonal to the sagittal axis; a larger k
    gives longer take-off and landing phases (the path goes further along the sagittal axis)."""
    reach = []
    for k in (10.0, 20.0):
        _, path = check_cubic(Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 1.0, 0.0), k, k)
        assert (path.v > 0).all()
        reach.append(float(np.max(np.abs(path.x))))
    assert reach[1] > reach[0] > 0.5


def test_fig_11_7_pure_reorientation_k_10_and_20():
    """Fig. 11.7: q_i = (5, 0, 0) to q_f = (5, 0, pi/2), same position: the robot leaves it and comes back along a
    Cartesian path of nonzero length with the new orientation."""
    for k in (10.0, 20.0):
        _, path = check_cubic(Pose2D(5.0, 0.0, 0.0), Pose2D(5.0, 0.0, math.pi / 2), k, k)
        assert path.length() > 1.0 and (path.v > 0).all()


def test_straight_goal_with_large_k_has_two_cusps_taken_by_continuity():
    """q_i = (0, 0, 0) to q_f = (1, 0, 0) with k = 5 > 3 d: x' = 5 - 12 s (1 - s) vanishes twice (forward, back,
    forward); theta stays 0 and v~ flips sign at the two exact stationary points instead."""
    plan, path = check_cubic(Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 0.0, 0.0), 5.0, 5.0)
    assert len(plan.stationary) == 2 and cusp_count(path) == 2
    np.testing.assert_array_equal(path.theta, 0.0)
    assert len(plan.sample(11)) == 11


@pytest.mark.parametrize("goal", [Pose2D(0.0, 0.0, math.pi), Pose2D(2.0, 0.0, math.pi)])
def test_reorientation_by_pi_on_the_line_is_refused(goal):
    """q_i = (0, 0, 0) to (0, 0, pi) or (2, 0, pi): the cubic reverses once, and would arrive backward."""
    with pytest.raises(PlanningError, match="reverses its direction of motion 1 time"):
        plan_cubic(Pose2D(0.0, 0.0, 0.0), goal, 5.0)
