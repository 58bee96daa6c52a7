"""Planning via parameterized inputs (section 11.5.3, (11.48)-(11.51)) on the (2,n) chained form and for the unicycle.

Every end-state check is made twice: with the module's closed-form integration and with an independent fixed-step
RK4 of the (2,n) chained form (or of the unicycle's geometric model (11.42)) driven by the planned inputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.core.cartesian_polynomial import PlanningError
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.parameterized_inputs import (
    INPUT_CLASSES,
    TRANSFORMS,
    ChainedInputPlan,
    basis,
    basis_integral,
    chained_endpoints,
    input_matrix,
    input_vector,
    parameterized_path,
    plan_parameterized,
    plan_unicycle_parameterized,
)

coord = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
turn = st.floats(min_value=0.2, max_value=6.5).flatmap(lambda m: st.sampled_from([m, -m]))


def _stage_points(s_f: float, pieces: int, steps_per_piece: int) -> tuple[np.ndarray, float]:
    """RK4 stage abscissae (start, mid, end of each step) on n equal pieces of [0, s_f], nudged strictly inside their
    piece (so a piecewise-constant input is sampled on the right side of its steps); shape (steps, 3)."""
    h_piece = s_f / pieces
    h = h_piece / steps_per_piece
    i = np.arange(steps_per_piece)
    rows = []
    for piece in range(pieces):
        lo = piece * h_piece
        stages = lo + np.stack([i * h, (i + 0.5) * h, (i + 1) * h], axis=1)
        rows.append(np.clip(stages, lo + 1e-9 * h_piece, lo + h_piece - 1e-9 * h_piece))
    return np.concatenate(rows), h


def rk4_chained(plan: ChainedInputPlan, steps_per_piece: int = 400) -> np.ndarray:
    """z(s_f) by fixed-step RK4 of z1' = v1, z2' = v2, zk' = z(k-1) v1 with the planned inputs v(s)."""
    n = plan.n
    stages, h = _stage_points(plan.s_f, n - 1, steps_per_piece)
    v1, v2 = plan.inputs(stages)
    z = np.array(plan.z_i, dtype=float)

    def rhs(z: np.ndarray, a: float, b: float) -> np.ndarray:
        return np.concatenate([[a, b], z[1:-1] * a])

    for k in range(len(stages)):
        k1 = rhs(z, v1[k, 0], v2[k, 0])
        k2 = rhs(z + h / 2 * k1, v1[k, 1], v2[k, 1])
        k3 = rhs(z + h / 2 * k2, v1[k, 1], v2[k, 1])
        k4 = rhs(z + h * k3, v1[k, 2], v2[k, 2])
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def rk4_unicycle(start: Pose2D, inputs: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], s_f: float,
                 pieces: int, steps_per_piece: int = 400) -> np.ndarray:
    """q(s_f) by RK4 of the geometric model (11.42): x' = v~ cos(theta), y' = v~ sin(theta), theta' = w~."""
    stages, h = _stage_points(s_f, pieces, steps_per_piece)
    v, w = inputs(stages)
    q = np.array(start, dtype=float)

    def rhs(q: np.ndarray, vv: float, ww: float) -> np.ndarray:
        return np.array([vv * math.cos(q[2]), vv * math.sin(q[2]), ww])

    for k in range(len(stages)):
        k1 = rhs(q, v[k, 0], w[k, 0])
        k2 = rhs(q + h / 2 * k1, v[k, 1], w[k, 1])
        k3 = rhs(q + h / 2 * k2, v[k, 1], w[k, 1])
        k4 = rhs(q + h * k3, v[k, 2], w[k, 2])
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return q


# ---- (11.50), (11.51): the linear system --------------------------------------------------------------------------


@pytest.mark.parametrize("delta", [2.0, -2.0, 0.7, -math.pi, 5.3])
def test_d_matrix_and_vector_for_2_3_are_11_51_exactly(delta):
    z_i = (0.3, -1.25, 0.8)
    z_f = (0.3 + delta, 0.4, -2.1)
    delta = z_f[0] - z_i[0]  # Delta as the planner sees it (0.3 + delta - 0.3 need not be delta bit for bit)
    sgn = math.copysign(1.0, delta)
    D_book = np.array([[abs(delta), delta**2 / 2], [sgn * delta**2 / 2, delta**3 / 6]])
    d_book = np.array([z_f[1] - z_i[1], z_f[2] - z_i[2] - z_i[1] * delta])
    np.testing.assert_array_equal(input_matrix(delta, 3), D_book)
    np.testing.assert_array_equal(input_vector(z_i, z_f), d_book)
    plan = plan_parameterized(z_i, z_f)
    np.testing.assert_array_equal(plan.coefficients, np.linalg.solve(D_book, d_book))


@pytest.mark.parametrize("delta", [1.5, -0.8])
def test_d_matrix_and_vector_for_2_4_by_hand(delta):
    # rows k = 2, 3, 4: sgn^(k-2) int of the (k-1)-fold integral of s^j over [0, L], L = |Delta|
    L, sgn = abs(delta), math.copysign(1.0, delta)
    D_hand = np.array([[L, L**2 / 2, L**3 / 3],
                       [sgn * L**2 / 2, sgn * L**3 / 6, sgn * L**4 / 12],
                       [L**3 / 6, L**4 / 24, L**5 / 60]])
    np.testing.assert_allclose(input_matrix(delta, 4), D_hand, rtol=1e-14)
    z_i, z_f = (0.1, 0.5, -0.3, 0.7), (0.1 + delta, -0.2, 0.9, 1.1)
    d_hand = [z_f[1] - z_i[1], z_f[2] - z_i[2] - z_i[1] * delta,
              z_f[3] - z_i[3] - z_i[2] * delta - z_i[1] * delta**2 / 2]
    np.testing.assert_allclose(input_vector(z_i, z_f), d_hand, rtol=1e-14)


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7])
@pytest.mark.parametrize("delta", [1.0, -1.0, 0.05, 6.0])
def test_d_is_invertible_for_every_class_when_delta_nonzero(input_class, n, delta):
    # D(Delta) has rows and columns of very different sizes (powers of |Delta|); equilibrated, it is well conditioned
    D = input_matrix(delta, n, input_class)
    assert D.shape == (n - 1, n - 1)
    D = D / np.abs(D).max(axis=1, keepdims=True)
    D = D / np.abs(D).max(axis=0, keepdims=True)
    assert np.linalg.cond(D) < 1e9


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize("n", [3, 4])
def test_delta_zero_is_refused_saying_what_to_do(input_class, n):
    z = tuple(range(n))
    with pytest.raises(PlanningError, match=r"via point.*2 pi"):
        plan_parameterized(z, (0.0, *[v + 1 for v in z[1:]]), input_class)


def test_bad_requests_are_refused():
    with pytest.raises(ValueError, match="same length"):
        plan_parameterized((0.0, 1.0, 2.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="input_class"):
        plan_parameterized((0.0, 1.0, 2.0), (1.0, 1.0, 1.0), "splines")  # type: ignore[arg-type]
    with pytest.raises(PlanningError, match="non-finite"):
        plan_parameterized((0.0, math.nan, 2.0), (1.0, 1.0, 1.0))


# ---- closed-form integration against independent RK4 ----------------------------------------------------------------


CASES = [((0.0, 1.0, -0.5), (1.2, -0.3, 0.8)),
         ((0.5, 0.0, 0.0), (-1.0, 2.0, -1.5)),
         ((0.2, -1.0, 0.4, 0.9), (2.2, 0.5, -0.6, 1.3)),
         ((1.0, 0.3, -0.2, 0.1), (-2.5, -0.4, 1.1, -0.7)),
         ((0.0, 0.1, 0.2, 0.3, 0.4), (1.5, -0.5, 0.6, -0.2, 0.8))]


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize(("z_i", "z_f"), CASES)
def test_inputs_drive_the_chained_form_to_z_f_rk4(input_class, z_i, z_f):
    plan = plan_parameterized(z_i, z_f, input_class)
    np.testing.assert_allclose(plan.state(plan.s_f), z_f, atol=1e-12)
    np.testing.assert_allclose(plan.state(0.0), z_i, atol=1e-15)
    np.testing.assert_allclose(rk4_chained(plan), z_f, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(INPUT_CLASSES), st.integers(min_value=2, max_value=5), st.data())
def test_closed_form_reaches_z_f_for_any_endpoints(input_class, n, data):
    z_i = data.draw(st.lists(coord, min_size=n, max_size=n))
    delta = data.draw(turn)
    z_f = [z_i[0] + delta, *data.draw(st.lists(coord, min_size=n - 1, max_size=n - 1))]
    plan = plan_parameterized(z_i, z_f, input_class)
    D, d, c = input_matrix(plan.delta, n, input_class), input_vector(z_i, z_f), np.array(plan.coefficients)
    # backward-error scale: a short turn with a large reconfiguration needs large coefficients (up to 1e8 here)
    scale = 1.0 + float(np.max(np.abs(D) @ np.abs(c)))
    assert np.max(np.abs(D @ c - d)) <= 1e-13 * scale
    np.testing.assert_allclose(plan.state(plan.s_f), z_f, atol=1e-12 * scale)
    if scale < 1e3:
        np.testing.assert_allclose(plan.state(plan.s_f), z_f, atol=1e-9)


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
def test_state_is_the_integral_of_the_chained_form_everywhere(input_class):
    # the closed form z(s) satisfies z1' = v1, z2' = v2, zk' = z(k-1) v1 at interior points (central differences)
    plan = plan_parameterized((0.2, -1.0, 0.4, 0.9), (2.2, 0.5, -0.6, 1.3), input_class)
    h = 1e-6
    s = np.linspace(0.05, plan.s_f - 0.05, 37)
    s = s[np.abs(np.remainder(s, plan.s_f / 3) - plan.s_f / 6) < plan.s_f / 6 - 2 * h]  # away from the steps
    dz = (plan.state(s + h) - plan.state(s - h)) / (2 * h)
    z = plan.state(s)
    v1, v2 = plan.inputs(s)
    np.testing.assert_allclose(dz[0], v1, atol=1e-7)
    np.testing.assert_allclose(dz[1], v2, atol=1e-7)
    np.testing.assert_allclose(dz[2:], z[1:-1] * v1, atol=1e-7)


def test_inputs_are_of_the_announced_shape():
    z_i, z_f = (0.5, 0.2, -0.1, 0.3), (-1.5, 0.7, 0.4, -0.2)
    s = np.linspace(0.0, 2.0, 401)
    for input_class in INPUT_CLASSES:
        plan = plan_parameterized(z_i, z_f, input_class)
        v1, v2 = plan.inputs(s)
        np.testing.assert_array_equal(v1, -1.0)  # (11.48): sgn(Delta), Delta = -2
        c = plan.coefficients
        if input_class == "polynomial":  # (11.49)
            np.testing.assert_allclose(v2, c[0] + c[1] * s + c[2] * s**2, rtol=1e-13)
        elif input_class == "sinusoidal":
            np.testing.assert_allclose(v2, c[0] + c[1] * np.cos(np.pi * s / 2) + c[2] * np.cos(2 * np.pi * s / 2),
                                       atol=1e-12)
        else:
            expected = np.select([s < 2 / 3, s < 4 / 3], [c[0], c[1]], c[2])
            np.testing.assert_array_equal(v2, expected)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(INPUT_CLASSES), st.integers(min_value=0, max_value=3), st.integers(min_value=1, max_value=4),
       st.floats(min_value=0.3, max_value=7.0))
def test_basis_integrals_differentiate_back(input_class, j, p, length):
    # d/ds F_j^p = F_j^(p-1): the p-fold integrals are exact
    n = 5
    s = np.linspace(0.01, 0.99, 23) * length
    h = 1e-6 * length
    if input_class == "piecewise_constant":  # stay off the steps
        piece = length / (n - 1)
        s = s[np.abs(np.remainder(s, piece) - piece / 2) < piece / 2 - 2 * h]
    deriv = (basis_integral(input_class, j, p, n, length, s + h) - basis_integral(input_class, j, p, n, length, s - h))
    np.testing.assert_allclose(deriv / (2 * h), basis_integral(input_class, j, p - 1, n, length, s), atol=1e-6)
    np.testing.assert_array_equal(basis_integral(input_class, j, p, n, length, 0.0), 0.0)
    np.testing.assert_array_equal(basis(input_class, j, n, length, s), basis_integral(input_class, j, 0, n, length, s))


# ---- the unicycle: (11.23) / (11.52) and the input change (11.24) --------------------------------------------------


START, GOAL = Pose2D(1.0, 2.0, 0.3), Pose2D(-2.0, 4.0, 2.0)


def test_chained_endpoints_of_the_two_transforms():
    z_i, z_f = chained_endpoints(START, GOAL, "11.23")
    c, s = math.cos(0.3), math.sin(0.3)
    assert z_i == pytest.approx((0.3, 1.0 * c + 2.0 * s, 1.0 * s - 2.0 * c), abs=1e-15)  # (11.23)
    z_i, z_f = chained_endpoints(START, GOAL, "11.52")
    assert z_i == (0.3 - 2.0, 0.0, 0.0)  # (11.52): z2,i = z3,i = 0
    c, s = math.cos(2.0), math.sin(2.0)
    assert z_f == pytest.approx((0.0, -3.0 * c + 2.0 * s, -3.0 * s - 2.0 * c), abs=1e-15)


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_unicycle_path_hits_start_and_goal(transform, input_class):
    path = parameterized_path(START, GOAL, transform, input_class, samples=301)
    assert np.allclose(path.start, START, atol=1e-9)
    end = path.end
    assert math.isclose(end.x, GOAL.x, abs_tol=1e-9) and math.isclose(end.y, GOAL.y, abs_tol=1e-9)
    assert abs(wrap_angle(end.theta - GOAL.theta)) <= 1e-9
    assert path.s[0] == 0.0 and math.isclose(path.s[-1], abs(GOAL.theta - START.theta), rel_tol=1e-15)


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_unicycle_path_is_feasible_11_40_and_follows_11_42(transform, input_class):
    plan = plan_unicycle_parameterized(START, GOAL, transform, input_class)
    s = np.linspace(0.01, plan.chained.s_f - 0.01, 101)
    h = 1e-6
    s = s[np.abs(s - plan.chained.s_f / 2) > 2 * h]  # the piecewise-constant v~2 steps at s_f / 2 (n - 1 = 2 pieces)
    x1, y1, t1 = plan.poses(s + h)
    x0, y0, t0 = plan.poses(s - h)
    dx, dy, dtheta = (x1 - x0) / (2 * h), (y1 - y0) / (2 * h), (t1 - t0) / (2 * h)
    theta = plan.poses(s)[2]
    v, w = plan.geometric_inputs(s)
    # pure rolling (11.40): x' sin(theta) - y' cos(theta) = 0; then the geometric model (11.42) with (11.24)'s inputs
    np.testing.assert_allclose(dx * np.sin(theta) - dy * np.cos(theta), 0.0, atol=1e-7)
    np.testing.assert_allclose(dx, v * np.cos(theta), atol=1e-7)
    np.testing.assert_allclose(dy, v * np.sin(theta), atol=1e-7)
    np.testing.assert_allclose(dtheta, w, atol=1e-7)


@pytest.mark.parametrize("input_class", INPUT_CLASSES)
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_geometric_inputs_11_24_drive_the_unicycle_to_the_goal_rk4(transform, input_class):
    plan = plan_unicycle_parameterized(START, GOAL, transform, input_class)
    q = rk4_unicycle(START, plan.geometric_inputs, plan.chained.s_f, pieces=2)
    assert q == pytest.approx([GOAL.x, GOAL.y, GOAL.theta], abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(coord, coord, st.floats(-math.pi, math.pi), coord, coord, st.floats(-math.pi, math.pi),
       st.sampled_from(TRANSFORMS), st.sampled_from(INPUT_CLASSES))
def test_any_start_and_goal_with_a_turn_are_reached(x0, y0, t0, x1, y1, t1, transform, input_class):
    if abs(wrap_angle(t1 - t0)) < 0.05:
        return
    start, goal = Pose2D(x0, y0, t0), Pose2D(x1, y1, t1)
    plan = plan_unicycle_parameterized(start, goal, transform, input_class)
    x, y, theta = plan.poses(np.array([0.0, plan.chained.s_f]))
    assert np.allclose([x[0], y[0], theta[0]], start, atol=1e-9)
    assert math.isclose(x[1], goal.x, abs_tol=1e-9) and math.isclose(y[1], goal.y, abs_tol=1e-9)
    assert abs(wrap_angle(theta[1] - goal.theta)) <= 1e-9
    # z1 is monotone (v~1 = sgn(Delta)): theta stays between theta_i and theta_f (section 11.5.3, Fig. 11.8)
    path = plan.geometric(101)
    lo, hi = sorted((path.theta[0], path.theta[-1]))
    assert np.all((path.theta >= lo - 1e-12) & (path.theta <= hi + 1e-12))


def test_pure_reorientation_11_52_is_a_rotation_on_the_spot_and_11_23_is_not():
    # Fig. 11.10
    start, goal = Pose2D(5.0, 0.0, 0.0), Pose2D(5.0, 0.0, math.pi / 2)
    on_spot = parameterized_path(start, goal, "11.52")
    np.testing.assert_allclose(on_spot.x, 5.0, atol=1e-15)
    np.testing.assert_allclose(on_spot.y, 0.0, atol=1e-15)
    np.testing.assert_allclose(on_spot.v, 0.0, atol=1e-15)
    assert math.isclose(on_spot.theta[-1], math.pi / 2, rel_tol=1e-15)
    roundabout = parameterized_path(start, goal, "11.23")
    assert roundabout.length() > 0.3  # a Cartesian path that leads back to the start position
    assert math.isclose(roundabout.x[-1], 5.0, abs_tol=1e-9) and math.isclose(roundabout.y[-1], 0.0, abs_tol=1e-9)


def test_11_52_makes_the_manoeuvre_invariant_to_position_and_11_23_does_not():
    # section 11.5.3: with (11.52) z2,i = 0, so the size of the manoeuvre does not depend on where the robot is
    start, goal = Pose2D(0.0, 0.0, 0.2), Pose2D(1.0, 0.5, 1.4)
    far_start, far_goal = Pose2D(20.0, -15.0, 0.2), Pose2D(21.0, -14.5, 1.4)
    near, far = parameterized_path(start, goal, "11.52"), parameterized_path(far_start, far_goal, "11.52")
    np.testing.assert_allclose(far.x - 20.0, near.x, atol=1e-12)
    np.testing.assert_allclose(far.y + 15.0, near.y, atol=1e-12)
    near23, far23 = parameterized_path(start, goal, "11.23"), parameterized_path(far_start, far_goal, "11.23")
    assert np.max(np.hypot(far23.x - 20.0 - near23.x, far23.y + 15.0 - near23.y)) > 0.3
    assert far23.length() > 1.4 * near23.length()


def test_parallel_parking_singular_case_and_the_two_ways_round_it():
    # Fig. 11.9: theta_i = theta_f
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 1.0, 0.0)
    with pytest.raises(PlanningError, match=r"via point.*theta_f \+ 2 pi.*shortest_turn=False"):
        plan_unicycle_parameterized(start, goal)
    # theta_f + 2 pi: same final configuration after a full turn
    full_turn = parameterized_path(start, Pose2D(0.0, 1.0, 2 * math.pi), shortest_turn=False)
    assert math.isclose(full_turn.theta[-1], 2 * math.pi, rel_tol=1e-15)
    assert np.allclose(full_turn.end, goal, atol=1e-9)
    # a via point with theta_v != theta_i: two consecutive plans
    via = Pose2D(1.0, 0.5, math.pi / 2)
    first, second = parameterized_path(start, via), parameterized_path(via, goal)
    assert np.allclose(first.end, via, atol=1e-9) and np.allclose(second.start, via, atol=1e-9)
    assert np.allclose(second.end, goal, atol=1e-9)


def test_shortest_turn_wraps_the_goal_heading_and_can_be_turned_off():
    start, goal = Pose2D(0.0, 0.0, 3.0), Pose2D(1.0, 0.0, -3.0)  # 2 pi - 6 = 0.28 rad the short way
    short = plan_unicycle_parameterized(start, goal)
    assert math.isclose(short.chained.delta, 2 * math.pi - 6.0, rel_tol=1e-12)
    long = plan_unicycle_parameterized(start, goal, shortest_turn=False)
    assert long.chained.delta == -6.0
    for plan in (short, long):
        x, y, theta = plan.poses(np.array(plan.chained.s_f))
        assert math.isclose(float(x), 1.0, abs_tol=1e-9) and math.isclose(float(y), 0.0, abs_tol=1e-9)
        assert abs(wrap_angle(float(theta) + 3.0)) < 1e-9


def test_unknown_transform_is_refused():
    with pytest.raises(ValueError, match="transform"):
        plan_unicycle_parameterized(START, GOAL, "11.99")  # type: ignore[arg-type]
