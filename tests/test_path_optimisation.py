"""Over-parameterised optimisation of the cubic Cartesian path (section 11.5.5): k_i, k_f for clearance or curvature.

Clearances and curvatures are re-computed here independently of the optimiser's batched evaluation: from
`plan_cubic(...).position` / `.geometric_inputs` (the cubic of section 11.5.3, (11.46), (11.47)) and, for distances,
from a plain per-point implementation (point-segment distance, winding-number inside test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.core.cartesian_polynomial import PlanningError, plan_cubic
from stack.core.geometry import Pose2D
from stack.core.path_optimisation import (
    Circle,
    CubicFamily,
    NoCollisionFreePath,
    ObstacleSet,
    Polygon,
    default_k_range,
    optimise_cubic,
    pattern_search,
    signed_distance,
)

coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
S = np.linspace(0.0, 1.0, 101)  # the optimiser's default samples


def brute_signed_distance(vertices: list[tuple[float, float]], px: float, py: float) -> float:
    """Distance to the boundary by point-segment distances, sign by the winding number (negative inside)."""
    best, winding = math.inf, 0.0
    for (ax, ay), (bx, by) in zip(vertices, vertices[1:] + vertices[:1], strict=True):
        ex, ey = bx - ax, by - ay
        t = 0.0 if ex == ey == 0 else min(max(((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey), 0.0), 1.0)
        best = min(best, math.hypot(px - ax - t * ex, py - ay - t * ey))
        ux, uy, wx, wy = ax - px, ay - py, bx - px, by - py
        winding += math.atan2(ux * wy - uy * wx, ux * wx + uy * wy)
    return -best if abs(winding) > math.pi else best


def path_clearance(start: Pose2D, goal: Pose2D, k_i: float, k_f: float, obstacles) -> float:
    x, y = plan_cubic(start, goal, k_i, k_f).position(S)
    return float(np.min(ObstacleSet(obstacles).clearance(x, y)))


def path_max_curvature(start: Pose2D, goal: Pose2D, k_i: float, k_f: float) -> float:
    v, w = plan_cubic(start, goal, k_i, k_f).geometric_inputs(S)  # (11.46), (11.47): kappa = w~ / v~
    return float(np.max(np.abs(w / v)))


# ---- signed distances ---------------------------------------------------------------------------------------------


def test_circle_signed_distance():
    d = signed_distance(Circle(1.0, 2.0, 0.5), np.array([1.0, 1.0, 4.0, 1.3]), np.array([2.0, 2.5, 6.0, 2.0]))
    np.testing.assert_allclose(d, [-0.5, 0.0, 4.5, -0.2], atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(coord, coord)
def test_square_signed_distance_is_the_box_sdf(px, py):
    # axis-aligned square [-1, 2] x [0.5, 1.5]; both vertex orders
    square = [(-1.0, 0.5), (2.0, 0.5), (2.0, 1.5), (-1.0, 1.5)]
    qx, qy = abs(px - 0.5) - 1.5, abs(py - 1.0) - 0.5
    box = math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)
    for vertices in (square, square[::-1]):
        assert float(signed_distance(Polygon(tuple(vertices)), px, py)) == pytest.approx(box, abs=1e-12)


L_SHAPE = [(0.0, 0.0), (3.0, 0.0), (3.0, 1.0), (1.0, 1.0), (1.0, 3.0), (0.0, 3.0)]  # non-convex


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 4.0), st.floats(-1.0, 4.0))
def test_non_convex_polygon_signed_distance_matches_brute_force(px, py):
    got = float(signed_distance(Polygon(tuple(L_SHAPE)), px, py))
    assert got == pytest.approx(brute_signed_distance(L_SHAPE, px, py), abs=1e-12)


def test_non_convex_polygon_notch_is_outside_and_arms_inside():
    d = signed_distance(Polygon(tuple(L_SHAPE)), np.array([2.0, 0.5, 2.5, 0.5]), np.array([2.0, 2.5, 0.5, 0.5]))
    np.testing.assert_allclose(d, [1.0, -0.5, -0.5, -0.5], atol=1e-15)


def test_obstacle_set_keeps_the_given_order_and_takes_the_nearest():
    obstacles = [Polygon(((5.0, 5.0), (6.0, 5.0), (6.0, 6.0))), Circle(0.0, 0.0, 1.0), Circle(3.0, 0.0, 0.5)]
    field = ObstacleSet(obstacles)
    x, y = np.array([[0.0, 2.0], [3.0, 5.5]]), np.array([[0.0, 0.0], [0.0, 5.2]])
    each = field.each(x, y)
    assert each.shape == (2, 2, 3)
    for j, o in enumerate(obstacles):
        np.testing.assert_allclose(each[..., j], signed_distance(o, x, y), atol=1e-15)
    np.testing.assert_allclose(field.clearance(x, y), each.min(axis=-1))
    assert np.all(np.isinf(ObstacleSet([]).clearance(x, y)))


def test_path_clearance_with_a_floor_is_exact_above_it_and_at_most_the_floor_below():
    field = ObstacleSet([Circle(0.0, 0.0, 1.0), Polygon(tuple(L_SHAPE)), Polygon(((4.0, 4.0), (5.0, 4.0), (5.0, 5.0)))])
    rng = np.random.default_rng(3)
    p = rng.uniform(-2, 6, (40, 30)) + 1j * rng.uniform(-2, 6, (40, 30))
    exact = field.clearance(p.real, p.imag).min(axis=1)
    np.testing.assert_allclose(field.path_clearance(p), exact, atol=1e-15)
    floor = np.median(exact)
    pruned = field.path_clearance(p, floor)
    above = exact > floor
    np.testing.assert_allclose(pruned[above], exact[above], atol=1e-15)
    assert np.all(pruned[~above] <= floor)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord, st.floats(0.1, 2.0), st.booleans()), min_size=1, max_size=4),
       st.integers(min_value=0, max_value=2**32 - 1))
def test_culled_path_clearance_is_exact(specs, seed):
    # circles and triangles: culling by bounding discs and coarse samples must not change the minimum
    obstacles = [Circle(cx, cy, r) if is_circle else Polygon(((cx - r, cy - r), (cx + r, cy - 0.5 * r), (cx, cy + r)))
                 for cx, cy, r, is_circle in specs]
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, 101)
    p = (rng.uniform(-6, 6, (7, 1)) + rng.uniform(-8, 8, (7, 1)) * t + rng.uniform(-4, 4, (7, 1)) * t**2
         + 1j * (rng.uniform(-6, 6, (7, 1)) + rng.uniform(-8, 8, (7, 1)) * t + rng.uniform(-4, 4, (7, 1)) * t**3))
    for field in (ObstacleSet(obstacles), ObstacleSet([o for o in obstacles if isinstance(o, Polygon)])):
        if len(field):
            exact = field.clearance(p.real, p.imag).min(axis=1)
            np.testing.assert_allclose(field.path_clearance(p), exact, atol=1e-12)


def test_bad_obstacles_are_refused():
    with pytest.raises(ValueError):
        Circle(0.0, 0.0, -1.0)
    with pytest.raises(ValueError):
        Polygon(((0.0, 0.0), (1.0, 0.0)))
    with pytest.raises(TypeError):
        ObstacleSet([(0.0, 0.0, 1.0)])  # type: ignore[list-item]


# ---- the batched family and the pattern search ----------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(coord, coord, st.floats(-math.pi, math.pi), coord, coord, st.floats(-math.pi, math.pi),
       st.floats(0.2, 20.0), st.floats(0.2, 20.0), st.booleans())
def test_family_matches_the_cubic_planner(x0, y0, t0, x1, y1, t1, k_i, k_f, backward):
    start, goal = Pose2D(x0, y0, t0), Pose2D(x1, y1, t1)
    sign = -1.0 if backward else 1.0
    try:
        cubic = plan_cubic(start, goal, sign * k_i, sign * k_f)
    except PlanningError:  # an odd number of motion inversions (cartesian_polynomial refuses those)
        return
    family = CubicFamily(start, goal, len(S))
    x, y = family.positions(np.array([[sign * k_i, sign * k_f]]))
    ex, ey = cubic.position(S)
    scale = 1.0 + max(abs(x0), abs(y0), abs(x1), abs(y1), k_i, k_f)
    np.testing.assert_allclose(x[0], ex, atol=1e-12 * scale)
    np.testing.assert_allclose(y[0], ey, atol=1e-12 * scale)
    v, w = cubic.geometric_inputs(S)
    if np.min(np.abs(v)) > 1e-3 * np.max(np.abs(v)):
        kappa = float(family.max_curvature(np.array([[sign * k_i, sign * k_f]]))[0])
        assert kappa == pytest.approx(float(np.max(np.abs(w / v))), rel=1e-9, abs=1e-7)


def test_pattern_search_finds_a_quadratic_minimum_and_respects_the_box():
    def f(u: np.ndarray) -> np.ndarray:
        return (u[:, 0] - 0.3) ** 2 + 3 * (u[:, 1] + 0.7) ** 2 + 0.5 * (u[:, 0] - 0.3) * (u[:, 1] + 0.7)

    x, fx, n = pattern_search(f, [2.0, 2.0], 0.5, [-3.0, -3.0], [3.0, 3.0], tol=1e-6)
    assert x == pytest.approx([0.3, -0.7], abs=1e-5)
    assert fx == pytest.approx(0.0, abs=1e-9) and n > 0
    # minimum outside the box: ends on the boundary, at the box's best point
    x, _, _ = pattern_search(f, [2.0, 2.0], 0.5, [1.0, -3.0], [3.0, 3.0], tol=1e-6)
    assert x[0] == pytest.approx(1.0, abs=1e-9)
    assert x[1] == pytest.approx(-0.7 - 0.5 * 0.7 / 6, abs=1e-5)  # d/du1 = 6 (u1 + 0.7) + 0.5 (1 - 0.3) = 0


def test_pattern_search_never_returns_worse_than_its_best_start_and_uses_every_start():
    def bumpy(u: np.ndarray) -> np.ndarray:  # two basins; the deeper one at (2, 2)
        return np.minimum((u[:, 0] + 2) ** 2 + (u[:, 1] + 2) ** 2, (u[:, 0] - 2) ** 2 + (u[:, 1] - 2) ** 2 - 1.0)

    x, fx, _ = pattern_search(bumpy, [[-2.5, -1.5], [1.0, 1.5]], 0.25, [-4, -4], [4, 4], tol=1e-7)
    assert x == pytest.approx([2.0, 2.0], abs=1e-6) and fx == pytest.approx(-1.0, abs=1e-9)
    flat = lambda u: np.ones(len(u))  # noqa: E731
    x, fx, _ = pattern_search(flat, [0.5, 0.5], 0.25, [0, 0], [1, 1])
    assert list(x) == [0.5, 0.5] and fx == 1.0


def test_bounded_pattern_search_takes_the_same_steps():
    def f(u: np.ndarray) -> np.ndarray:
        return np.abs(u[:, 0] - 0.2) + 2 * np.abs(u[:, 1] - 0.4) + 0.1 * np.sin(7 * u[:, 0])

    def lazy(u: np.ndarray, bound: np.ndarray) -> np.ndarray:
        values = f(u)
        return np.where(values >= bound, np.inf, values)  # "some value >= bound"

    a = pattern_search(f, [[-1.0, 1.0], [1.0, -1.0]], 0.3, [-2, -2], [2, 2], tol=1e-5)
    b = pattern_search(lazy, [[-1.0, 1.0], [1.0, -1.0]], 0.3, [-2, -2], [2, 2], tol=1e-5, bounded=True)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1] and a[2] == b[2]


# ---- optimisation: clearance ----------------------------------------------------------------------------------------


AROUND_START, AROUND_GOAL = Pose2D(0.0, 0.0, math.pi / 4), Pose2D(4.0, 0.0, -math.pi / 4)
IN_THE_WAY = [Circle(2.0, 0.0, 0.4)]
SCENE = [Circle(2.0, 0.0, 0.4), Circle(0.6, 1.7, 0.3), Polygon(((1.3, 1.9), (2.7, 1.9), (2.7, 2.3), (1.3, 2.3))),
         Polygon(((3.4, 1.0), (4.4, 1.0), (4.4, 2.0), (4.0, 2.0), (4.0, 1.4), (3.4, 1.4)))]  # the last non-convex


def test_an_obstacle_on_the_straight_line_is_gone_around():
    # the segment start-goal passes through the circle's centre
    assert float(signed_distance(IN_THE_WAY[0], 2.0, 0.0)) < 0
    result = optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY)
    assert result.clearance > 0.1 and result.value == result.clearance
    assert result.clearance == pytest.approx(path_clearance(AROUND_START, AROUND_GOAL, result.k_i, result.k_f,
                                                            IN_THE_WAY), abs=1e-12)
    assert result.clearance_lower_bound > 0
    assert np.min(np.hypot(result.path.x - 2.0, result.path.y)) > 0.4
    assert np.allclose(result.path.start, AROUND_START, atol=1e-12) and np.allclose(result.path.end, AROUND_GOAL,
                                                                                    atol=1e-12)
    assert result.k_i > 0 and result.k_f > 0


@pytest.mark.parametrize("obstacles", [IN_THE_WAY, SCENE], ids=["circle", "scene"])
def test_the_optimum_beats_every_grid_point_and_random_samples(obstacles):
    k_lo, k_hi = default_k_range(AROUND_START, AROUND_GOAL)
    grid = 9
    result = optimise_cubic(AROUND_START, AROUND_GOAL, obstacles, grid=grid)
    assert result.clearance > 0
    ks = np.geomspace(k_lo, k_hi, grid)
    grid_best = max(path_clearance(AROUND_START, AROUND_GOAL, a, b, obstacles) for a in ks for b in ks)
    assert result.clearance >= grid_best + 1e-3  # the local refinement improves on the grid here
    rng = np.random.default_rng(11)
    samples = np.exp(rng.uniform(math.log(k_lo), math.log(k_hi), (300, 2)))
    random_best = max(path_clearance(AROUND_START, AROUND_GOAL, a, b, obstacles) for a, b in samples)
    assert result.clearance >= random_best
    # the clearance is not decided by the start or the goal (which no k can change)
    assert result.clearance < float(np.min(ObstacleSet(obstacles).clearance(np.array([0.0, 4.0]), np.zeros(2))))


def test_backward_motion_gives_negative_k():
    result = optimise_cubic(Pose2D(4.0, 0.0, math.pi + math.pi / 4), Pose2D(0.0, 0.0, math.pi - math.pi / 4),
                            IN_THE_WAY, backward=True)
    assert result.k_i < 0 and result.k_f < 0
    assert np.all(result.path.v <= 0) and result.clearance > 0.1


def test_robot_radius_and_min_clearance_are_honoured():
    plain = optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY)
    padded = optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY, robot_radius=0.1)
    assert padded.clearance == pytest.approx(plain.clearance - 0.1, abs=1e-3)
    with pytest.raises(NoCollisionFreePath, match="best clearance found"):
        optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY, min_clearance=plain.clearance + 0.05)


# ---- optimisation: infeasible cases ---------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["start", "goal"])
def test_start_or_goal_inside_an_obstacle_is_reported_infeasible(where):
    inside = [Circle(0.0, 0.0, 0.5) if where == "start" else Circle(4.0, 0.0, 0.5), Circle(9.0, 9.0, 1.0)]
    with pytest.raises(NoCollisionFreePath, match=rf"no collision-free member.*{where} position") as info:
        optimise_cubic(AROUND_START, AROUND_GOAL, inside)
    assert info.value.best_clearance == pytest.approx(-0.5) and info.value.best_k is None
    with pytest.raises(NoCollisionFreePath, match=where):
        optimise_cubic(AROUND_START, AROUND_GOAL, [Polygon(((3.5, -0.5), (4.5, -0.5), (4.0, 0.5)))] if where == "goal"
                       else [Polygon(((-0.5, -0.5), (0.5, -0.5), (0.0, 0.5)))])


def test_no_collision_free_member_is_said_clearly():
    # aligned, collinear start and goal: every member of the cubic family is the segment itself (y(s) = 0)
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(4.0, 0.0, 0.0)
    with pytest.raises(NoCollisionFreePath, match=r"no collision-free member of the cubic family exists.*"
                                                  r"best clearance found -?\d") as info:
        optimise_cubic(start, goal, [Circle(2.0, 0.0, 0.5)])
    assert info.value.best_clearance <= 0 and info.value.best_k is not None
    assert isinstance(info.value, PlanningError)
    with pytest.raises(NoCollisionFreePath, match="no collision-free member"):
        optimise_cubic(start, goal, [Circle(2.0, 0.0, 0.5)], objective="min_max_curvature")


def test_bad_requests_are_refused():
    with pytest.raises(PlanningError, match="at least one obstacle"):
        optimise_cubic(AROUND_START, AROUND_GOAL)
    with pytest.raises(PlanningError, match="k_range"):
        optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY, k_range=(-1.0, 2.0))
    with pytest.raises(ValueError, match="objective"):
        optimise_cubic(AROUND_START, AROUND_GOAL, IN_THE_WAY, objective="shortest")  # type: ignore[arg-type]
    with pytest.raises(PlanningError):
        optimise_cubic(Pose2D(math.nan, 0.0, 0.0), AROUND_GOAL, IN_THE_WAY)


# ---- optimisation: curvature ----------------------------------------------------------------------------------------


PARKING = [(Pose2D(0.0, 0.0, 0.0), Pose2D(3.0, 2.0, math.pi / 2)),  # a parking manoeuvre (cf. Fig. 11.5)
           (Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 1.0, 0.0)),  # parallel parking (Fig. 11.6)
           (Pose2D(1.0, 1.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2))]  # pure reorientation (Fig. 11.7)


@pytest.mark.parametrize(("start", "goal"), PARKING)
def test_min_max_curvature_is_no_worse_than_the_books_k(start, goal):
    result = optimise_cubic(start, goal, objective="min_max_curvature", k_range=(0.5, 40.0))
    assert result.value == result.max_curvature
    assert result.value == pytest.approx(path_max_curvature(start, goal, result.k_i, result.k_f), rel=1e-9)
    for k in (1.0, 2.0, 5.0, 10.0, 20.0):  # k = 5 of Fig. 11.5, 10 and 20 of Figs. 11.6, 11.7
        assert result.value <= path_max_curvature(start, goal, k, k) + 1e-12
    rng = np.random.default_rng(5)
    for a, b in np.exp(rng.uniform(math.log(0.5), math.log(40.0), (100, 2))):
        assert result.value <= path_max_curvature(start, goal, a, b)


def test_min_max_curvature_with_obstacles_stays_collision_free():
    free = optimise_cubic(AROUND_START, AROUND_GOAL, objective="min_max_curvature")
    mid = len(free.path.x) // 2
    blocking = [Circle(float(free.path.x[mid]), float(free.path.y[mid]), 0.3)]  # right on the unconstrained optimum
    assert path_clearance(AROUND_START, AROUND_GOAL, free.k_i, free.k_f, blocking) < 0
    constrained = optimise_cubic(AROUND_START, AROUND_GOAL, blocking, objective="min_max_curvature")
    assert constrained.clearance > 0
    assert path_clearance(AROUND_START, AROUND_GOAL, constrained.k_i, constrained.k_f, blocking) > 0
    assert constrained.max_curvature > free.max_curvature
    assert constrained.value == pytest.approx(path_max_curvature(AROUND_START, AROUND_GOAL, constrained.k_i,
                                                                 constrained.k_f), rel=1e-9)
