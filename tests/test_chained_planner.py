"""Chained-form transforms (11.23), (11.52), (11.24) and the chained-form cubic planner (11.5.3, Figs. 11.8-11.10)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stack.core.chained_form import (
    ORIGIN_11_23,
    ChainedInputs,
    ChainedOrigin,
    ChainedState,
    from_chained,
    from_chained_arrays,
    from_chained_relative,
    inputs_from_unicycle,
    inputs_to_unicycle,
    origin_11_52,
    to_chained,
    to_chained_relative,
)
from stack.core.chained_planner import automatic_via_point, plan_chained
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, Twist2D, wrap_angle

coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)
speed = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
transforms = st.sampled_from(["11.52", "11.23"])


def angle_error(a: float, b: float) -> float:
    return abs(wrap_angle(a - b))


# --- the coordinate and input changes ---------------------------------------------------------------------------------

@given(poses, poses)
def test_11_52_round_trip(pose, ref):
    origin = origin_11_52(ref, ref.theta + 0.3)
    z = to_chained_relative(pose, origin)
    back = from_chained_relative(z, origin)
    assert math.isclose(back.x, pose.x, abs_tol=1e-9) and math.isclose(back.y, pose.y, abs_tol=1e-9)
    assert math.isclose(back.theta, pose.theta, abs_tol=1e-12)  # unwrapped: theta = z1 + theta_f
    # and the other way round, from chained coordinates
    again = to_chained_relative(from_chained_relative(z, origin), origin)
    assert np.allclose(again, z, rtol=0, atol=1e-9)
    # the array inverse is the same map
    x, y, th = from_chained_arrays([z.z1], [z.z2], [z.z3], origin)
    assert (x[0], y[0], th[0]) == pytest.approx(tuple(back), abs=1e-12)


@given(poses)
def test_11_52_with_zero_origin_is_11_23(pose):
    assert to_chained_relative(pose, ORIGIN_11_23) == pytest.approx(tuple(to_chained(pose)), abs=1e-12)
    z = to_chained(pose)
    assert from_chained_relative(z, ChainedOrigin()) == pytest.approx(tuple(from_chained(z)), abs=1e-12)


def test_11_52_by_hand():
    # start (1, 2), goal heading pi/2; the robot at (1, 3) heading pi/2 is 1 m straight ahead of the start position
    z = to_chained_relative(Pose2D(1.0, 3.0, math.pi / 2), ChainedOrigin(1.0, 2.0, math.pi / 2))
    assert z == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)
    # at the start pose itself z2 = z3 = 0 (section 11.5.3: (11.52) implies z2,i = 0)
    assert to_chained_relative(Pose2D(1.0, 2.0, 0.3), ChainedOrigin(1.0, 2.0, 1.0))[1:] == (0.0, 0.0)


@given(poses, poses, speed, speed)
def test_11_24_input_change_inverse_with_11_52(pose, ref, v, omega):
    z = to_chained_relative(pose, origin_11_52(ref, ref.theta))
    back = inputs_to_unicycle(z, inputs_from_unicycle(z, Twist2D(v, omega)))
    assert math.isclose(back.v, v, abs_tol=1e-9) and back.omega == omega
    u = ChainedInputs(omega, v)
    again = inputs_from_unicycle(z, inputs_to_unicycle(z, u))
    assert math.isclose(again.v2, u.v2, abs_tol=1e-9) and again.v1 == u.v1


@settings(deadline=None)
@given(poses, poses, speed, speed)
def test_11_52_turns_the_unicycle_into_the_chained_form_11_24(pose, ref, v1, v2):
    # z1' = v1, z2' = v2, z3' = z2 v1 with z from (11.52) and the inputs mapped by (11.24): central differences
    origin, h = origin_11_52(ref, ref.theta - 0.4), 1e-5
    z = to_chained_relative(pose, origin)
    tw = inputs_to_unicycle(z, ChainedInputs(v1, v2))

    def moved(dt: float) -> ChainedState:
        # exact unicycle (11.13) motion under constant (v, omega) for dt, in the form without v / omega
        half = tw.omega * dt / 2
        chord = tw.v * dt * (math.sin(half) / half if half != 0.0 else 1.0)
        dx, dy = chord * math.cos(pose.theta + half), chord * math.sin(pose.theta + half)
        th = pose.theta + tw.omega * dt
        return to_chained_relative(Pose2D(pose.x + dx, pose.y + dy, th), origin)

    ahead, behind = moved(h), moved(-h)
    rate = [(a - b) / (2 * h) for a, b in zip(ahead, behind, strict=True)]
    assert rate[0] == pytest.approx(v1, abs=1e-6)
    assert rate[1] == pytest.approx(v2, abs=1e-5)
    assert rate[2] == pytest.approx(z.z2 * v1, abs=1e-5)


# --- the planner ------------------------------------------------------------------------------------------------------

def check_plan(path, start: Pose2D, goal: Pose2D, n: int = 201):
    """Boundary poses analytically (1e-9) and sampled, and the rolling constraint (11.40) along the whole path."""
    for pose, ref in ((path.pose(0.0), start), (path.pose(path.s_end), goal)):
        assert pose.distance_to(ref) < 1e-9 and angle_error(pose.theta, ref.theta) < 1e-9
    sampled = path.geometric(n)
    for pose, ref in ((sampled.start, start), (sampled.end, goal)):
        assert pose.distance_to(ref) < 1e-9 and angle_error(pose.theta, ref.theta) < 1e-9
    scale = 1.0 + float(np.max(np.abs(sampled.v)))
    for seg in path.segments:
        s = np.linspace(0.0, 1.0, n)
        z1, z2, z3 = seg.chained(s)
        v1, v2 = seg.chained_inputs(s)
        *_, theta = seg.configuration(s)
        # the boundary conditions of the cubic: z at both ends, including z2 = z3' / z1'
        assert np.allclose([z1[0], z2[0], z3[0]], seg.z_i, rtol=0, atol=1e-9)
        assert np.allclose([z1[-1], z2[-1], z3[-1]], seg.z_f, rtol=0, atol=1e-9)
        # x', y' by the chain rule through the inverse of (11.52)/(11.23), independently of (11.24)
        c, sn = np.cos(theta), np.sin(theta)
        dx = v2 * c - z2 * v1 * sn + z2 * v1 * sn + z3 * v1 * c  # z3' = z2 z1' = z2 v1
        dy = v2 * sn + z2 * v1 * c - z2 * v1 * c + z3 * v1 * sn
        assert np.max(np.abs(dx * sn - dy * c)) < 1e-9 * scale  # (11.40)
        v, w = seg.geometric_inputs(s)
        assert np.max(np.abs(dx - v * c)) < 1e-9 * scale and np.max(np.abs(dy - v * sn)) < 1e-9 * scale  # (11.42)
        np.testing.assert_array_equal(w, seg.delta)  # theta' = z1' = Delta: theta linear in s
        # and by central differences of the sampled configuration, which knows nothing of the formulas
        h = 1e-6
        s_in = s[1:-1]
        xa, ya, _ = seg.configuration(s_in + h)
        xb, yb, _ = seg.configuration(s_in - h)
        fdx, fdy = (xa - xb) / (2 * h), (ya - yb) / (2 * h)
        th = theta[1:-1]
        assert np.max(np.abs(fdx * np.sin(th) - fdy * np.cos(th))) < 1e-6 * scale
    return sampled


@settings(deadline=None)
@given(poses, poses, transforms)
def test_chained_planner_hits_poses_and_is_admissible_for_random_poses(start, goal, transform):
    assume(angle_error(goal.theta, start.theta) > 1e-3)  # nearly singular plans are huge (z2 ~ 1 / Delta)
    path = plan_chained(start, goal, transform=transform)
    assert len(path.segments) == 1
    check_plan(path, start, goal)


@settings(deadline=None)
@given(poses, coord, coord, transforms, st.sampled_from(["via_point", "full_turn"]))
def test_singular_case_theta_i_equal_theta_f_for_random_poses(start, x, y, transform, singular):
    goal = Pose2D(x, y, start.theta)
    assume(start.distance_to(goal) > 1e-3)
    path = plan_chained(start, goal, transform=transform, singular=singular)
    sampled = check_plan(path, start, goal)
    if singular == "full_turn":
        assert path.full_turn and sampled.theta[-1] - sampled.theta[0] == pytest.approx(2 * math.pi)
    else:
        assert path.via is not None and len(path.segments) == 2 and path.s_end == 2.0
        assert path.pose(1.0).distance_to(path.via) < 1e-9
        assert angle_error(path.via.theta, start.theta) >= math.pi / 8 - 1e-12


@settings(deadline=None)
@given(poses, poses)
def test_chained_cubic_is_the_parameterized_input_plan_11_48_to_11_51(start, goal):
    # v~1 = sgn(Delta), v~2 = c0 + c1 s on s in [0, |Delta|], with D c = d (11.51), gives the same z(s) (s rescaled)
    assume(angle_error(goal.theta, start.theta) > 1e-2)
    seg = plan_chained(start, goal).segments[0]
    (z1i, z2i, z3i), (_, z2f, z3f), delta = seg.z_i, seg.z_f, seg.delta
    sg = math.copysign(1.0, delta)
    D = np.array([[abs(delta), delta**2 / 2], [sg * delta**2 / 2, delta**3 / 6]])
    d = np.array([z2f - z2i, z3f - z3i - z2i * delta])
    c0, c1 = np.linalg.solve(D, d)
    s = np.linspace(0.0, 1.0, 51)
    r = abs(delta) * s
    z1, z2, z3 = seg.chained(s)
    np.testing.assert_allclose(z1, z1i + sg * r, atol=1e-9)
    np.testing.assert_allclose(z2, z2i + c0 * r + c1 * r**2 / 2, atol=1e-7 * (1 + abs(c0) + abs(c1)))
    np.testing.assert_allclose(z3, z3i + sg * (z2i * r + c0 * r**2 / 2 + c1 * r**3 / 6),
                               atol=1e-7 * (1 + abs(c0) + abs(c1)))


def test_alpha_beta_by_hand():
    # (11.52), q_i = (0, 0, 0), q_f = (1, 1, pi/2): z_i = (-pi/2, 0, 0), z_f = (0, 1, 1), Delta = pi/2;
    # alpha_3 = z2,f Delta - 3 z3,f = pi/2 - 3, beta_3 = z2,i Delta + 3 z3,i = 0
    seg = plan_chained(Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2)).segments[0]
    assert seg.z_i == pytest.approx((-math.pi / 2, 0.0, 0.0), abs=1e-15)
    assert seg.z_f == pytest.approx((0.0, 1.0, 1.0), abs=1e-15)
    assert seg.alpha_3 == pytest.approx(math.pi / 2 - 3.0) and seg.beta_3 == pytest.approx(0.0, abs=1e-15)


def cusp_count(path) -> int:
    signs = np.sign(path.v[np.abs(path.v) > 1e-12])
    return int(np.count_nonzero(np.diff(signs)))


@pytest.mark.parametrize("transform", ["11.23", "11.52"])
def test_fig_11_8_the_two_parking_manoeuvres(transform):
    """Fig. 11.8, the poses of Fig. 11.5: q_i = (0, 0, 0) to (2, 2, pi/2), a manoeuvre like the cubic one (no cusp),
    and to (-1, 2, pi/2), which has a cusp: theta only moves monotonically from theta_i to theta_f."""
    start = Pose2D(0.0, 0.0, 0.0)
    for goal, cusps in ((Pose2D(2.0, 2.0, math.pi / 2), 0), (Pose2D(-1.0, 2.0, math.pi / 2), 1)):
        sampled = check_plan(plan_chained(start, goal, transform=transform), start, goal)
        assert cusp_count(sampled) == cusps
        assert (np.diff(sampled.theta) > 0).all() and sampled.theta[-1] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("transform", ["11.23", "11.52"])
def test_fig_11_9_parallel_parking_via_point_and_full_turn(transform):
    """Fig. 11.9, the pose of Fig. 11.6: q_i = (0, 0, 0) to q_f = (0, 1, 0), theta_i = theta_f. Left: through the
    automatic via point q_v = (0, 0.5, pi/2); right: theta_f = theta_i + 2 pi, a complete rotation on the way."""
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 1.0, 0.0)
    assert automatic_via_point(start, goal) == pytest.approx((0.0, 0.5, math.pi / 2))
    via = plan_chained(start, goal, transform=transform)
    assert via.via == pytest.approx((0.0, 0.5, math.pi / 2))
    check_plan(via, start, goal)
    turn = plan_chained(start, goal, transform=transform, singular="full_turn")
    sampled = check_plan(turn, start, goal)
    assert sampled.theta[-1] - sampled.theta[0] == pytest.approx(2 * math.pi)
    # a via point can also be given
    mine = plan_chained(start, goal, transform=transform, via=Pose2D(0.5, 0.5, math.pi / 4))
    check_plan(mine, start, goal)


def test_fig_11_10_pure_reorientation_11_23_moves_11_52_rotates_on_the_spot():
    """Fig. 11.10, the pose of Fig. 11.7: q_i = (5, 0, 0) to q_f = (5, 0, pi/2). With (11.23) z2,i != z2,f and
    z3,i != z3,f, so the reorientation takes a Cartesian path, the longer the further the robot is from the origin
    (z2,i = 5 here; z scales with it, and so does the path); with (11.52) z2 = z3 = 0 all along: a rotation on the
    spot."""
    start, goal = Pose2D(5.0, 0.0, 0.0), Pose2D(5.0, 0.0, math.pi / 2)
    moving = check_plan(plan_chained(start, goal, transform="11.23"), start, goal)
    assert moving.length() > 0.3
    near = plan_chained(Pose2D(1.0, 0.0, 0.0), Pose2D(1.0, 0.0, math.pi / 2), transform="11.23").geometric()
    assert near.length() == pytest.approx(moving.length() / 5, rel=1e-9)
    spot = check_plan(plan_chained(start, goal, transform="11.52"), start, goal)
    np.testing.assert_allclose(spot.x, 5.0, atol=1e-12)
    np.testing.assert_allclose(spot.y, 0.0, atol=1e-12)
    np.testing.assert_allclose(spot.v, 0.0, atol=1e-12)
    np.testing.assert_allclose(spot.w, math.pi / 2)


@given(poses, poses, coord, coord)
@settings(deadline=None)
def test_11_52_plan_does_not_depend_on_where_the_robot_is(start, goal, dx, dy):
    """(11.52) makes the manoeuvre invariant to a translation of both poses (section 11.5.3); (11.23) does not."""
    assume(angle_error(goal.theta, start.theta) > 1e-2)
    a = plan_chained(start, goal).geometric(51)
    b = plan_chained(Pose2D(start.x + dx, start.y + dy, start.theta),
                     Pose2D(goal.x + dx, goal.y + dy, goal.theta)).geometric(51)
    scale = 1.0 + float(np.max(np.abs(a.x - a.x[0])) + np.max(np.abs(a.y - a.y[0])))
    assert np.max(np.abs(b.x - dx - a.x)) < 1e-9 * scale and np.max(np.abs(b.y - dy - a.y)) < 1e-9 * scale


def test_11_23_plan_depends_on_where_the_robot_is():
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2)
    a = plan_chained(start, goal, transform="11.23").geometric(51)
    b = plan_chained(Pose2D(3.0, -2.0, 0.0), Pose2D(4.0, -1.0, math.pi / 2), transform="11.23").geometric(51)
    assert np.max(np.abs(b.x - 3.0 - a.x)) > 0.01


def test_shortest_turn_and_explicit_heading():
    start, goal = Pose2D(0.0, 0.0, 3.0), Pose2D(1.0, 0.0, -3.0)
    short = plan_chained(start, goal)
    assert short.segments[0].delta == pytest.approx(2 * math.pi - 6.0)
    literal = plan_chained(start, goal, shortest_turn=False)
    assert literal.segments[0].delta == pytest.approx(-6.0)
    check_plan(literal, start, goal)


def test_refusals():
    start = Pose2D(0.0, 0.0, 0.0)
    with pytest.raises(PlanningError, match="coincide"):
        plan_chained(start, Pose2D(0.0, 0.0, 2 * math.pi))
    with pytest.raises(PlanningError, match="non-finite"):
        plan_chained(start, Pose2D(math.nan, 0.0, 1.0))
    with pytest.raises(PlanningError, match="transform"):
        plan_chained(start, Pose2D(1.0, 0.0, 1.0), transform="11.25")  # type: ignore[arg-type]
    with pytest.raises(PlanningError, match="singular"):
        plan_chained(start, Pose2D(1.0, 0.0, 1.0), singular="ignore")  # type: ignore[arg-type]
    with pytest.raises(PlanningError, match="via point"):
        plan_chained(start, Pose2D(0.0, 1.0, 0.0), via=Pose2D(0.0, 0.5, 0.0))
