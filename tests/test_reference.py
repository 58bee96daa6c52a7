"""Reference generation (section 11.6.1): flat outputs (11.57)-(11.60) of the built-in and planner references."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.core import reference
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.planners import Limits, plan
from stack.core.reference import AnalyticReference, RefSample

coord = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
radius = st.floats(min_value=0.5, max_value=5.0, allow_nan=False)
rate = st.floats(min_value=0.05, max_value=1.0, allow_nan=False)
sign = st.sampled_from([-1.0, 1.0])
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
times = st.floats(min_value=0.0, max_value=200.0, allow_nan=False)
ks = st.sampled_from([0, 1])

H = 1e-5  # finite-difference step [s]


def finite_differences(ref, t: float) -> tuple[float, float, float, float, float]:
    """x_d', y_d' by central differences of x_d, y_d only; theta_d, v_d by (11.58), (11.59) from them (k = 0 and
    k = 1 both returned through the caller); w_d as the central difference of theta_d."""
    before, after = ref.sample(t - H), ref.sample(t + H)
    dx = (after.x_d - before.x_d) / (2 * H)
    dy = (after.y_d - before.y_d) / (2 * H)
    dtheta = wrap_angle(after.theta_d - before.theta_d) / (2 * H)
    return dx, dy, math.atan2(dy, dx), math.hypot(dx, dy), dtheta


def check_flat_outputs(ref, t: float, k: int) -> None:
    """(11.57)-(11.60) at time t against finite differences of the reference's own x_d(t), y_d(t)."""
    s = ref.sample(t)
    dx, dy, heading, speed, dtheta = finite_differences(ref, t)
    scale = max(1.0, speed)
    assert abs(s.xdot_d - dx) < 1e-6 * scale and abs(s.ydot_d - dy) < 1e-6 * scale
    assert abs(wrap_angle(s.theta_d - (heading + k * math.pi))) < 1e-6 / speed  # (11.58)
    assert s.v == pytest.approx(-speed if k else speed, rel=1e-6, abs=1e-9)  # (11.59), its sign from k
    assert s.w == pytest.approx(dtheta, rel=1e-5, abs=1e-6)  # (11.60) = theta_d'
    # (11.57): x_d' = v_d cos(theta_d), y_d' = v_d sin(theta_d)
    assert s.v * math.cos(s.theta_d) == pytest.approx(s.xdot_d, abs=1e-12 * scale)
    assert s.v * math.sin(s.theta_d) == pytest.approx(s.ydot_d, abs=1e-12 * scale)
    assert -math.pi < s.theta_d <= math.pi


@settings(max_examples=60, deadline=None)
@given(coord, coord, radius, rate, sign, angle, times, ks)
def test_circle_flat_outputs_11_58_to_11_60_match_finite_differences(xc, yc, R, w, direction, phase, t, k):
    ref = reference.circle((xc, yc), R, direction * w, phase, k)
    check_flat_outputs(ref, t, k)
    s = ref.sample(t)
    assert s.v == pytest.approx((-1 if k else 1) * R * w) and s.w == pytest.approx(direction * w)  # constant


@settings(max_examples=60, deadline=None)
@given(coord, coord, radius, radius, rate, sign, times, ks)
def test_eight_flat_outputs_11_58_to_11_60_match_finite_differences(xc, yc, R1, R2, w, direction, t, k):
    ref = reference.eight((xc, yc), R1, R2, direction * w * 0.2, k)
    check_flat_outputs(ref, t, k)
    # persistent, with the bound stated in the docstring
    assert abs(ref.sample(t).v) >= 0.2 * w * min(2 * R1, R2 / 2) * (1 - 1e-9)


@settings(max_examples=40, deadline=None)
@given(coord, coord, angle, rate, times, ks)
def test_line_flat_outputs_11_58_to_11_60_match_finite_differences(x0, y0, heading, speed, t, k):
    ref = reference.line((x0, y0), heading, speed, k)
    check_flat_outputs(ref, t, k)
    s = ref.sample(t)
    assert s.w == 0.0 and s.pose.distance_to(Pose2D(x0, y0, 0.0)) == pytest.approx(speed * t, rel=1e-9, abs=1e-12)


def test_fig_11_14_circle_parameters():
    # R = 3 m, omega_d = 1/3 rad/s: v_d = R omega_d = 1 m/s; starts at (x_c + R, y_c) heading pi/2
    s = reference.circle().sample(0.0)
    assert s.pose == pytest.approx(Pose2D(3.0, 0.0, math.pi / 2))
    assert (s.v, s.w) == pytest.approx((1.0, 1.0 / 3.0))
    assert reference.circle().sample(2 * math.pi * 3).pose == pytest.approx(Pose2D(3.0, 0.0, math.pi / 2))


def test_fig_11_15_eight_parameters():
    # x_d = 3 sin(2 t / 15), y_d = 3 sin(t / 15): through the centre at t = 0 with velocity (0.4, 0.2) m/s
    ref = reference.eight()
    s = ref.sample(0.0)
    assert s.pose == pytest.approx(Pose2D(0.0, 0.0, math.atan2(0.2, 0.4)))
    assert s.v == pytest.approx(math.hypot(0.4, 0.2)) and s.w == pytest.approx(0.0, abs=1e-15)
    t = np.linspace(0.0, 2 * math.pi * 15, 4001)
    v = np.array([ref.sample(float(ti)).v for ti in t])
    assert v.min() == pytest.approx(0.139, abs=1e-3)  # persistent: |v_d| >= 0.139 m/s (11.59)
    assert ref.sample(2 * math.pi * 15).pose.distance_to(s.pose) < 1e-12  # period 2 pi / omega_d


@pytest.mark.parametrize("make", [lambda k: reference.circle(k=k), lambda k: reference.eight(k=k),
                                  lambda k: reference.line((1.0, 2.0), 0.3, 0.5, k=k),
                                  lambda k: reference.square(0.5, k=k)], ids=["circle", "eight", "line", "square"])
def test_backward_reference_k1_flips_theta_by_pi_and_negates_v_11_58_11_59(make):
    forward, backward = make(0), make(1)
    for t in np.linspace(0.0, 40.0, 81):
        f, b = forward.sample(float(t)), backward.sample(float(t))
        assert b.v < 0.0 < f.v and b.v == pytest.approx(-f.v)
        assert abs(wrap_angle(b.theta_d - f.theta_d - math.pi)) < 1e-12
        assert b.w == pytest.approx(f.w, abs=1e-15)
        # the Cartesian motion is the same
        assert (b.x_d, b.y_d, b.xdot_d, b.ydot_d) == pytest.approx((f.x_d, f.y_d, f.xdot_d, f.ydot_d), abs=1e-15)


def test_square_of_side_4_at_constant_speed():
    speed, side = 0.5, 4.0
    ref = reference.square(speed, corner=(1.0, -1.0))
    period = 4 * side / speed
    assert ref.period == period
    # the corners, counter-clockwise, and the heading of the side that starts at each
    corners = [(1.0, -1.0), (5.0, -1.0), (5.0, 3.0), (1.0, 3.0)]
    for i, (x, y) in enumerate(corners):
        s = ref.sample(i * side / speed)
        assert (s.x_d, s.y_d) == pytest.approx((x, y), abs=1e-12)
        assert abs(wrap_angle(s.theta_d - i * math.pi / 2)) < 1e-12
    assert ref.sample(period).pose == pytest.approx(ref.sample(0.0).pose, abs=1e-12)  # periodic
    # constant speed, w_d = 0 on the sides, and x_d', y_d' are the finite differences of x_d, y_d away from corners
    for t in np.linspace(0.0, 2 * period, 397):
        s = ref.sample(float(t))
        assert s.v == speed and s.w == 0.0 and math.hypot(s.xdot_d, s.ydot_d) == pytest.approx(speed)
        if min(abs(t % (side / speed)), abs(side / speed - t % (side / speed))) > 1e-3:
            dx, dy, heading, _, _ = finite_differences(ref, float(t))
            assert (dx, dy) == pytest.approx((s.xdot_d, s.ydot_d), abs=1e-6)
            assert abs(wrap_angle(heading - s.theta_d)) < 1e-6
    # the position is continuous across the corners (only the tangent jumps)
    t = np.arange(0.0, period, 0.01)
    xy = np.array([[ref.sample(float(ti)).x_d, ref.sample(float(ti)).y_d] for ti in t])
    assert np.max(np.hypot(*np.diff(xy, axis=0).T)) <= speed * 0.01 + 1e-9


def test_spin_is_a_rotation_on_the_spot_11_57():
    ref = reference.spin((1.0, 2.0), 0.5, -0.4)
    for t in (0.0, 1.0, 10.0):
        s = ref.sample(t)
        assert (s.x_d, s.y_d, s.v, s.w, s.xdot_d, s.ydot_d) == (1.0, 2.0, 0.0, -0.4, 0.0, 0.0)
        assert abs(wrap_angle(s.theta_d - (0.5 - 0.4 * t))) < 1e-12
    with pytest.raises(PlanningError, match="omega != 0"):
        reference.spin(omega=0.0)


def test_analytic_reference_at_a_rest_instant_takes_the_limit_from_the_right():
    # x_d = t^2, y_d = -t^2: at rest at t = 0, then moving along -pi/4; backward: along 3 pi / 4
    for k, expected in ((0, -math.pi / 4), (1, 3 * math.pi / 4)):
        ref = AnalyticReference(lambda t: t * t, lambda t: -t * t, lambda t: 2 * t, lambda t: -2 * t,
                                lambda t: 2.0, lambda t: -2.0, k)
        s = ref.sample(0.0)
        assert s.theta_d == pytest.approx(expected) and s.v == 0.0 and s.w == 0.0
        assert ref.sample(1e-3).theta_d == pytest.approx(expected)


def test_bad_reference_parameters_are_refused():
    with pytest.raises(PlanningError, match="k must be 0"):
        reference.circle(k=2)
    with pytest.raises(PlanningError, match="radius > 0"):
        reference.circle(radius=0.0)
    with pytest.raises(PlanningError, match="omega != 0"):
        reference.eight(omega=0.0)
    with pytest.raises(PlanningError, match="speed > 0"):
        reference.line(speed=0.0)
    with pytest.raises(PlanningError, match="speed > 0"):
        reference.square(-1.0)
    with pytest.raises(PlanningError, match="finite"):
        reference.circle(center=(math.nan, 0.0))


@pytest.fixture(scope="module")
def planned():
    return plan("cubic", Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 0.5), {}, Limits(0.5, 2.0)).trajectory


def test_reference_from_a_planner_trajectory_reproduces_its_pose_v_w(planned):
    ref = reference.from_trajectory(planned)
    rng = np.random.default_rng(0)
    for t in [*planned.t[::7], *rng.uniform(0.0, planned.duration, 50)]:
        s = ref.sample(float(t))
        assert isinstance(s, RefSample)
        assert s.pose == planned.pose(float(t))
        assert (s.v, s.w) == tuple(planned.twist(float(t)))
        # (11.57): x_d' = v_d cos(theta_d), y_d' = v_d sin(theta_d)
        assert (s.xdot_d, s.ydot_d) == pytest.approx((s.v * math.cos(s.theta_d), s.v * math.sin(s.theta_d)))
    # x_d', y_d' agree with the finite differences of the interpolated positions (to the planner's sampling)
    for t in rng.uniform(0.1, planned.duration - 0.1, 20):
        dx, dy, _, _, _ = finite_differences(ref, float(t))
        s = ref.sample(float(t))
        assert math.hypot(dx - s.xdot_d, dy - s.ydot_d) < 0.01 * max(abs(s.v), 0.1)
    # at rest outside the trajectory, its end poses held
    for t, end in ((-1.0, planned.t[0]), (planned.duration + 5.0, planned.t[-1])):
        s = ref.sample(t)
        assert s.pose == planned.pose(float(end)) and (s.v, s.w, s.xdot_d, s.ydot_d) == (0.0, 0.0, 0.0, 0.0)
