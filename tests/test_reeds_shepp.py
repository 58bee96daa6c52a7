"""Minimum-time Reeds-Shepp paths (section 11.5.5): the 48 sequence solvers, the optimum and its independent checks.

The checks never call the closed forms to judge them: the words rebuilt from the chapter's table, a numerical brute
force over them, and paths built by hand as upper bounds on the optimum.
Details: docs/testing.md#test_reeds_shepp
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.core.geometry import Pose2D, wrap_angle
from stack.core.odometry import step_exact
from stack.core.reeds_shepp import (
    GROUP_OF,
    WORDS,
    RSPath,
    Segment,
    all_paths,
    batch_lengths,
    plan_minimum_time,
    shortest_length,
    shortest_path,
    shortest_path_for_unicycle,
    solve_word,
)

HALF_PI = math.pi / 2
ORIGIN = Pose2D(0.0, 0.0, 0.0)
TURN = {"L": 1.0, "R": -1.0, "S": 0.0}

# ---------------------------------------------------------------------------------------------------------------
# The chapter's table, rebuilt independently: pattern, and the magnitudes of the elementary arcs from (a, b, e).

TABLE = {
    "I": ("C|C|C", lambda a, b, e: (a, b, e)),
    "II": ("C|CC", lambda a, b, e: (a, b, e)),
    "III": ("CC|C", lambda a, b, e: (a, b, e)),
    "IV": ("CC|CC", lambda a, b, e: (a, b, b, e)),
    "V": ("C|CC|C", lambda a, b, e: (a, b, b, e)),
    "VI": ("C|CSC|C", lambda a, b, e: (a, HALF_PI, e, HALF_PI, b)),
    "VII": ("C|CSC", lambda a, b, e: (a, HALF_PI, e, b)),
    "VIII": ("CSC|C", lambda a, b, e: (a, e, HALF_PI, b)),
    "IX": ("CSC", lambda a, b, e: (a, e, b)),
}


def chapter_words() -> dict[str, str]:
    """word -> group, instantiating each pattern: adjacent arcs turn opposite ways (two arcs on one circle would be
    one arc), the direction of motion flips at each cusp '|' only, and the C_pi/2 S C_pi/2 of group VI turns opposite
    ways at its two ends (as in L+S+R+, Reeds-Shepp 8.11)."""
    words: dict[str, str] = {}
    for group, (pattern, _) in TABLE.items():
        pieces = pattern.replace("|", "")
        for first_sign, arcs in itertools.product("+-", itertools.product("LR", repeat=pieces.count("C"))):
            turns = iter(arcs)
            kinds = [next(turns) if ch == "C" else "S" for ch in pieces]
            if any(a == b != "S" for a, b in itertools.pairwise(kinds)):
                continue
            if group == "VI" and kinds[1] == kinds[3]:
                continue
            signs, sign = [], first_sign
            for ch in pattern:
                if ch == "|":
                    sign = "-" if sign == "+" else "+"
                else:
                    signs.append(sign)
            words["".join(kd + sg for kd, sg in zip(kinds, signs, strict=True))] = group
    return words


def group_magnitudes(group: str, a: float, b: float, e: float) -> tuple[float, ...]:
    return TABLE[group][1](a, b, e)


def word_lengths(word: str, magnitudes: tuple[float, ...]) -> list[Segment]:
    parts = [word[i:i + 2] for i in range(0, len(word), 2)]
    return [Segment(p[0], m if p[1] == "+" else -m) for p, m in zip(parts, magnitudes, strict=True)]


def integrate(start: Pose2D, segments: list[Segment] | tuple[Segment, ...], radius: float) -> Pose2D:
    """Closed-form unicycle motion along arcs / segments (not the module's integrator)."""
    x, y, th = start
    for kind, length in segments:
        if kind == "S":
            x, y = x + radius * length * math.cos(th), y + radius * length * math.sin(th)
        else:
            k = TURN[kind]
            th1 = th + k * length
            x, y = x + radius * k * (math.sin(th1) - math.sin(th)), y - radius * k * (math.cos(th1) - math.cos(th))
            th = th1
    return Pose2D(x, y, th)


def pose_error(a: Pose2D, b: Pose2D) -> float:
    return max(abs(a.x - b.x), abs(a.y - b.y), abs(wrap_angle(a.theta - b.theta)))


def random_pose(rng: np.random.Generator, scale: float) -> Pose2D:
    return Pose2D(float(rng.uniform(-scale, scale)), float(rng.uniform(-scale, scale)),
                  float(rng.uniform(-math.pi, math.pi)))


def check_word_shape(path: RSPath, tol: float = 1e-9) -> None:
    """Segments follow the word: kinds, signs, the pi/2 arcs of groups VI-VIII, the equal arcs of IV and V."""
    parts = [path.word[i:i + 2] for i in range(0, len(path.word), 2)]
    assert [s.kind for s in path.segments] == [p[0] for p in parts]
    for seg, p in zip(path.segments, parts, strict=True):
        assert seg.length * (1 if p[1] == "+" else -1) >= -tol, (path.word, path.segments)
    m = [abs(s.length) for s in path.segments]
    if path.group in ("IV", "V"):
        assert abs(m[1] - m[2]) < tol
    if path.group == "VI":
        assert abs(m[1] - HALF_PI) < tol and abs(m[3] - HALF_PI) < tol
    if path.group == "VII":
        assert abs(m[1] - HALF_PI) < tol
    if path.group == "VIII":
        assert abs(m[2] - HALF_PI) < tol


# ---------------------------------------------------------------------------------------------------------------
# The 48 sequences and their solvers


def test_the_48_words_and_nine_groups_are_the_chapters():
    expected = chapter_words()
    assert len(expected) == 48
    assert dict(GROUP_OF) == expected
    assert sorted(WORDS) == sorted(expected)
    counts = {g: sum(1 for w in WORDS if GROUP_OF[w] == g) for g in TABLE}
    assert counts == {"I": 4, "II": 4, "III": 4, "IV": 4, "V": 4, "VI": 4, "VII": 8, "VIII": 8, "IX": 8}


def test_each_sequence_solver_integrated_forward_lands_on_the_goal():
    rng = np.random.default_rng(11)
    feasible = dict.fromkeys(WORDS, 0)
    for _ in range(250):
        start, goal, radius = random_pose(rng, 4.0), random_pose(rng, 4.0), float(rng.uniform(0.3, 2.0))
        for i, word in enumerate(WORDS):
            path = solve_word(word if i % 2 else i, start, goal, radius)
            if path is None:
                continue
            feasible[word] += 1
            assert path.word == word and path.group == GROUP_OF[word]
            check_word_shape(path)
            assert pose_error(integrate(start, path.segments, radius), goal) < 1e-9
            assert pose_error(path.poses()[-1], goal) < 1e-9
            assert path.poses()[0] == start
    assert min(feasible.values()) > 0, {w: n for w, n in feasible.items() if n == 0}


def sample_in_bounds(rng: np.random.Generator, group: str) -> tuple[float, float, float]:
    """(a, b, e) inside the chapter's bounds for the group."""
    if group == "I":
        a, b, e = rng.dirichlet((1.0, 1.0, 1.0)) * rng.uniform(0.0, math.pi)
        return a, b, e
    if group in ("II", "III", "IV", "V"):
        b = rng.uniform(0.0, HALF_PI)
        return rng.uniform(0.0, b), b, rng.uniform(0.0, b)
    return rng.uniform(0.0, HALF_PI), rng.uniform(0.0, HALF_PI), rng.uniform(0.0, 3.0)


def test_each_solver_recovers_paths_of_its_word_and_every_word_is_the_optimum_somewhere():
    """Paths built from each word inside the chapter's bounds: the word's solver finds one at least as short, the
    optimum is no longer, and each of the 48 words turns out to be the optimum for some of these goals."""
    rng = np.random.default_rng(5)
    optimal_words = set()
    for word in WORDS:
        group = GROUP_OF[word]
        for _ in range(60):
            segments = word_lengths(word, group_magnitudes(group, *sample_in_bounds(rng, group)))
            built = sum(abs(s.length) for s in segments)
            goal = integrate(ORIGIN, segments, 1.0)
            path = solve_word(word, ORIGIN, goal, 1.0)
            assert path is not None, (word, segments)
            assert path.length <= built + 1e-9, (word, segments, path.segments)
            best = shortest_path(ORIGIN, goal, 1.0)
            assert best.length <= built + 1e-9
            if best.word == word and best.length < built + 1e-9:
                optimal_words.add(word)
    assert optimal_words == set(WORDS), sorted(set(WORDS) - optimal_words)


def test_any_chain_of_arcs_and_segments_is_no_shorter_than_the_optimum():
    """Dense sampling of short arc / segment chains of any shape (up to 6 pieces, not only the 48 words)."""
    rng = np.random.default_rng(7)
    n = 20000
    starts, goals, built = [], [], []
    for _ in range(n):
        k = int(rng.integers(1, 7))
        kinds = rng.choice(["L", "R", "S"], size=k)
        lengths = rng.uniform(-1.0, 1.0, size=k) * rng.choice([0.3, 1.0, 2.0])
        segments = [Segment(str(kd), float(ln)) for kd, ln in zip(kinds, lengths, strict=True)]
        start = random_pose(rng, 3.0)
        starts.append(start)
        goals.append(integrate(start, segments, 0.7))
        built.append(0.7 * sum(abs(s.length) for s in segments))
    lengths = batch_lengths(np.asarray(starts), np.asarray(goals), 0.7)
    assert np.all(lengths <= np.asarray(built) + 1e-9), int(np.argmax(lengths - np.asarray(built)))
    for i in range(0, n, 20):  # the path-building solver too
        assert shortest_path(starts[i], goals[i], 0.7).length <= built[i] + 1e-9


# ---------------------------------------------------------------------------------------------------------------
# Brute force over the 48 words: Gauss-Newton on each word's boundary equations, vectorised over guesses and queries


def _word_model(word: str) -> list[tuple[float, float, int, float]]:
    """Per piece: turn (+1 L, -1 R, 0 S), sign of motion, and its magnitude: parameter index j of (a, b, e), or -1 and
    a fixed magnitude (the pi/2 arcs)."""
    group = GROUP_OF[word]
    parts = [word[i:i + 2] for i in range(0, len(word), 2)]
    m0 = group_magnitudes(group, 0.0, 0.0, 0.0)
    unit = [group_magnitudes(group, *np.eye(3)[j]) for j in range(3)]
    model = []
    for i, part in enumerate(parts):
        j = next((j for j in range(3) if unit[j][i] - m0[i] == 1.0), -1)
        model.append((TURN[part[0]], 1.0 if part[1] == "+" else -1.0, j, m0[i]))
    return model


def brute_force_lengths(goals: np.ndarray, guesses: int, rng: np.random.Generator, iterations: int = 30) -> np.ndarray:
    """Shortest solution found by Newton's method over the 48 words (unit radius, start at the origin)."""
    best = np.full(len(goals), np.inf)
    gx, gy, gth = (np.repeat(goals[:, j], guesses) for j in range(3))
    dist = np.hypot(gx, gy)

    def run(model, p):
        """End pose, residual, and for each piece its signed length and (cos, sin, x, y) at its end."""
        x, y, th = np.zeros_like(gx), np.zeros_like(gx), np.zeros_like(gx)
        co, si = np.ones_like(gx), np.zeros_like(gx)
        pieces = []
        for k, sign, j, fixed in model:
            ln = sign * (p[j] if j >= 0 else fixed)
            if k == 0.0:
                x, y = x + ln * co, y + ln * si
            else:
                th = th + k * ln
                co1, si1 = np.cos(th), np.sin(th)
                x, y = x + k * (si1 - si), y - k * (co1 - co)
                co, si = co1, si1
            pieces.append((ln, co, si, x, y))
        r = (x - gx, y - gy, np.remainder(th - gth + math.pi, 2 * math.pi) - math.pi)
        return x, y, r, pieces

    for word in chapter_words():
        model = _word_model(word)
        p = rng.uniform(0.0, math.pi, size=(3, len(gx)))
        if any(k == 0.0 for k, *_ in model):  # e is the straight segment
            p[2] = rng.uniform(0.0, 1.0, size=len(gx)) * (dist + 4.0)
        for _ in range(iterations):
            x, y, r, pieces = run(model, p)
            # d end / d (signed length of piece i): the unit velocity at the end of piece i, plus the rest of the path
            # turned about that point; chain rule to the parameters
            J = [[np.zeros_like(gx) for _ in range(3)] for _ in range(3)]
            for (k, sign, j, _), (_, co, si, xi, yi) in zip(model, pieces, strict=True):
                if j >= 0:
                    J[0][j] = J[0][j] + sign * (co - k * (y - yi))
                    J[1][j] = J[1][j] + sign * (si + k * (x - xi))
                    J[2][j] = J[2][j] + sign * k
            # Newton step J d = -r by Cramer's rule, its length capped at 0.5
            (a, b, c), (d, e, f), (g, h, m) = J
            c0, c1, c2 = e * m - f * h, d * m - f * g, d * h - e * g
            det = a * c0 - b * c1 + c * c2
            det = np.where(np.abs(det) < 1e-14, 1e-14, det)
            r0, r1, r2 = (-ri for ri in r)
            s0, s1, s2 = r1 * m - f * r2, d * r2 - r1 * g, e * r2 - r1 * h
            step = np.stack((r0 * c0 - b * s0 - c * s2, a * s0 - r0 * c1 + c * s1, a * s2 - b * s1 + r0 * c2)) / det
            norm = np.sqrt((step * step).sum(axis=0))
            p = p + step * np.minimum(1.0, 0.5 / np.maximum(norm, 1e-300))
        _, _, r, pieces = run(model, p)
        ok = (np.max(np.abs(np.stack(r)), axis=0) < 1e-10) & np.all(p >= -1e-9, axis=0)
        length = sum(np.abs(piece[0]) for piece in pieces)
        best = np.minimum(best, np.where(ok, length, np.inf).reshape(len(goals), guesses).min(axis=1))
    return best


def test_no_brute_force_solution_over_the_48_words_beats_the_closed_form():
    """Uniform goals (unit radius: most words exist for goals this close), and goals reached by a path of a random word
    inside the chapter's bounds, so that every group is the optimum for some of them."""
    rng = np.random.default_rng(2024)
    n = 240
    scale = rng.choice([1.0, 2.5, 5.0], size=n)
    uniform = np.column_stack((rng.uniform(-1, 1, n) * scale, rng.uniform(-1, 1, n) * scale, rng.uniform(-3.1, 3.1, n)))
    built = []
    for word in map(str, rng.choice(WORDS, size=n)):
        magnitudes = group_magnitudes(GROUP_OF[word], *sample_in_bounds(rng, GROUP_OF[word]))
        built.append(integrate(ORIGIN, word_lengths(word, magnitudes), 1.0))
    goals = np.concatenate((uniform, np.asarray(built)))
    n = len(goals)
    brute = brute_force_lengths(goals, guesses=12, rng=rng, iterations=25)
    closed = batch_lengths(np.zeros((n, 3)), goals, 1.0)
    assert np.all(np.isfinite(brute))
    worse = np.flatnonzero(closed > brute + 1e-8)
    assert worse.size == 0, [(goals[i], closed[i], brute[i]) for i in worse]
    # and the brute force, whose guesses are random, does find the optimum on almost every query
    assert np.mean(brute <= closed + 1e-8) > 0.95


# ---------------------------------------------------------------------------------------------------------------
# The optimum


def test_optimal_paths_satisfy_the_chapters_bounds():
    """The table's bounds are necessary conditions: the chosen path must meet those of its group."""
    rng = np.random.default_rng(3)
    tol = 1e-9
    for _ in range(1500):
        path = shortest_path(ORIGIN, random_pose(rng, 4.0), 1.0)
        m = [abs(s.length) for s in path.segments]
        g = path.group
        if g == "I":
            assert sum(m) <= math.pi + tol
        elif g in ("II", "III", "IV", "V"):
            a, b, e = m[0], m[1], m[-1]
            assert a <= b + tol and e <= b + tol and b <= HALF_PI + tol, (path.word, m)
        else:  # VI .. IX: the two free arcs are the first and the last; VIII's b <= pi in the chapter, pi/2 here
            assert m[0] <= HALF_PI + tol and m[-1] <= HALF_PI + tol, (path.word, m)


def test_fig_11_12_examples():
    # group IX: three arcs/segments, no cusp; group V: four arcs, two cusps
    ix = shortest_path(Pose2D(0.0, 0.0, 0.0), Pose2D(4.0, 3.0, 1.2), 1.0)
    assert ix.group == "IX" and len(ix.segments) == 3 and len({s.length > 0 for s in ix.segments}) == 1
    goal = integrate(ORIGIN, word_lengths("L+R-L-R+", (0.4, 1.2, 1.2, 0.5)), 1.0)
    v = shortest_path(ORIGIN, goal, 1.0)
    assert v.group == "V" and v.word == "L+R-L-R+"
    assert abs(v.length - 3.3) < 1e-9


@pytest.mark.parametrize("dtheta", [0.01, 0.3, 1.5, 3.0, math.pi, -2.0])
def test_pure_reorientation_takes_as_long_as_turning_in_place(dtheta):
    """No motion turns faster than w_max: |dtheta| / w_max is a lower bound, and it is what turning in place (outside
    the chapter's family) would take. The family reaches it with C|C|C, w = w_max throughout."""
    w_max = 1.5
    plan = plan_minimum_time(ORIGIN, Pose2D(0.0, 0.0, dtheta), 0.5, w_max)
    assert plan.group == "I"
    assert math.isclose(plan.duration, abs(dtheta) / w_max, rel_tol=1e-12)
    assert np.allclose(plan.trajectory.w, math.copysign(w_max, dtheta))
    assert pose_error(plan.trajectory.pose(plan.duration), Pose2D(0.0, 0.0, dtheta)) < 1e-6


def test_start_equal_to_goal_gives_a_zero_length_path():
    pose = Pose2D(1.5, -2.0, 0.7)
    path = shortest_path(pose, pose, 0.5)
    assert path.length == 0.0
    assert shortest_length(pose, pose, 0.5) == 0.0
    assert batch_lengths(np.array([pose]), np.array([pose]), 0.5)[0] == 0.0
    traj = path.trajectory(1.0, 2.0, 0.01)
    assert traj.duration == 0.0 and traj.pose(0.0) == pose


def test_batch_equals_scalar_solvers():
    rng = np.random.default_rng(9)
    n = 5000
    scale = rng.choice([0.5, 2.0, 6.0, 30.0], size=n)[:, None]
    starts = np.column_stack((rng.uniform(-1, 1, (n, 2)) * scale, rng.uniform(-4, 4, n)))
    goals = np.column_stack((rng.uniform(-1, 1, (n, 2)) * scale, rng.uniform(-4, 4, n)))
    radius = 0.8
    batch = batch_lengths(starts, goals, radius)
    fast = np.array([shortest_length(Pose2D(*a), Pose2D(*b), radius) for a, b in zip(starts, goals, strict=True)])
    np.testing.assert_allclose(batch, fast, rtol=0, atol=1e-9)
    for i in range(0, n, 5):
        assert abs(shortest_path(Pose2D(*starts[i]), Pose2D(*goals[i]), radius).length - batch[i]) < 1e-9
    # chunking and broadcasting of one start against many goals
    np.testing.assert_allclose(batch_lengths(starts, goals, radius, chunk=7), batch, rtol=0, atol=0)
    one = batch_lengths(starts[0], goals[:50], radius)
    np.testing.assert_allclose(one, batch_lengths(np.repeat(starts[:1], 50, axis=0), goals[:50], radius), atol=0)


def test_all_paths_contains_the_shortest_and_only_valid_paths():
    rng = np.random.default_rng(1)
    for _ in range(50):
        start, goal = random_pose(rng, 3.0), random_pose(rng, 3.0)
        paths = all_paths(start, goal, 1.3)
        assert len({p.word for p in paths}) == len(paths)
        best = shortest_path(start, goal, 1.3)
        assert best.length == min(p.length for p in paths)
        for p in paths:
            assert pose_error(integrate(start, p.segments, 1.3), goal) < 1e-9


# ---------------------------------------------------------------------------------------------------------------
# Invariants (Hypothesis)

coord = st.floats(min_value=-8.0, max_value=8.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)
radii = st.floats(min_value=0.05, max_value=5.0, allow_nan=False)


@given(poses, poses, radii)
def test_shortest_path_lands_on_the_goal_and_is_consistent(start, goal, radius):
    path = shortest_path(start, goal, radius)
    check_word_shape(path)
    assert pose_error(integrate(start, path.segments, radius), goal) < 1e-9
    assert pose_error(path.poses()[-1], goal) < 1e-9
    assert abs(path.length - shortest_length(start, goal, radius)) < 1e-9
    assert abs(path.length - batch_lengths(np.array([start]), np.array([goal]), radius)[0]) < 1e-9
    # lower bounds: the Euclidean distance, and the turning needed
    assert path.length >= math.hypot(goal.x - start.x, goal.y - start.y) - 1e-9
    assert path.length >= radius * abs(wrap_angle(goal.theta - start.theta)) - 1e-9


@given(poses, poses, radii, st.floats(min_value=0.01, max_value=100.0))
def test_scaling(start, goal, radius, k):
    scaled = shortest_length(Pose2D(k * start.x, k * start.y, start.theta), Pose2D(k * goal.x, k * goal.y, goal.theta),
                             k * radius)
    assert math.isclose(scaled, k * shortest_length(start, goal, radius), rel_tol=1e-9, abs_tol=1e-9 * k)


@given(poses, poses, poses)
def test_invariance_under_rigid_motions(start, goal, frame):
    moved = [Pose2D(frame.x + math.cos(frame.theta) * p.x - math.sin(frame.theta) * p.y,
                    frame.y + math.sin(frame.theta) * p.x + math.cos(frame.theta) * p.y,
                    wrap_angle(p.theta + frame.theta)) for p in (start, goal)]
    assert abs(shortest_length(*moved, 1.0) - shortest_length(start, goal, 1.0)) < 1e-8


@given(coord, coord, angle)
def test_symmetries(x, y, phi):
    d = shortest_length(ORIGIN, Pose2D(x, y, phi), 1.0)
    assert abs(shortest_length(ORIGIN, Pose2D(-x, y, -phi), 1.0) - d) < 1e-9  # time flip
    assert abs(shortest_length(ORIGIN, Pose2D(x, -y, -phi), 1.0) - d) < 1e-9  # reflection
    assert abs(shortest_length(Pose2D(x, y, phi), ORIGIN, 1.0) - d) < 1e-9  # reversal: d(a, b) = d(b, a)


@given(poses, poses, poses, radii)
def test_triangle_inequality(a, b, c, radius):
    assert shortest_length(a, c, radius) <= shortest_length(a, b, radius) + shortest_length(b, c, radius) + 1e-9


@settings(max_examples=60, deadline=None)
@given(poses, poses, st.floats(min_value=0.1, max_value=3.0), st.floats(min_value=0.2, max_value=4.0),
       st.sampled_from([0.005, 0.02, 0.1]))
def test_trajectory_respects_the_unicycle_and_the_bounds(start, goal, v_max, w_max, dt):
    plan = plan_minimum_time(start, goal, v_max, w_max, dt)
    path, traj = plan.path, plan.trajectory
    assert plan.word == path.word and plan.group == path.group
    assert math.isclose(plan.duration, path.length / v_max, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(sum(plan.durations), plan.duration, rel_tol=1e-12, abs_tol=1e-12)
    for seg, d in zip(path.segments, plan.durations, strict=True):
        expected = abs(seg.length) / w_max if seg.kind != "S" else abs(seg.length) * path.radius / v_max
        assert math.isclose(d, expected, rel_tol=1e-12, abs_tol=1e-15)
    assert pose_error(traj.pose(0.0), start) < 1e-6 and pose_error(traj.pose(traj.duration), goal) < 1e-6
    assert abs(traj.duration - plan.duration) < 1e-9
    if plan.duration == 0.0:
        return
    assert np.all(np.diff(traj.t) > 0) and np.all(np.diff(traj.t) <= dt * (1 + 1e-9))
    assert np.allclose(np.abs(traj.v), v_max) and np.all(np.abs(traj.w) <= w_max * (1 + 1e-12))
    assert np.all((np.abs(traj.w) < 1e-12) | np.isclose(np.abs(traj.w), w_max))
    # nonholonomic constraint x' sin(theta) - y' cos(theta) = 0: each chord of an arc or segment points along the
    # mean heading, and the heading rate is the sampled w
    dx, dy, dth, h = np.diff(traj.x), np.diff(traj.y), np.diff(traj.theta), np.diff(traj.t)
    mid = traj.theta[:-1] + dth / 2
    assert np.max(np.abs(dx * np.sin(mid) - dy * np.cos(mid))) < 1e-9
    assert np.allclose(dth, traj.w[:-1] * h, atol=1e-9)
    # replay the sampled inputs (held over each interval) through exact odometry: lands on the goal
    pose = start
    for k in range(len(h)):
        pose = step_exact(pose, traj.v[k] * h[k], traj.w[k] * h[k])
    assert pose_error(pose, goal) < 1e-6


# ---------------------------------------------------------------------------------------------------------------
# Inputs


@pytest.mark.parametrize("v_max, w_max", [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (math.inf, 1.0), (1.0, math.nan)])
def test_unicycle_bounds_must_be_positive_and_finite(v_max, w_max):
    with pytest.raises(ValueError, match="must be finite and > 0"):
        shortest_path_for_unicycle(ORIGIN, Pose2D(1.0, 1.0, 0.0), v_max, w_max)


def test_radius_and_shapes_are_checked():
    with pytest.raises(ValueError, match="radius"):
        shortest_path(ORIGIN, ORIGIN, 0.0)
    with pytest.raises(ValueError, match="radius"):
        batch_lengths(np.zeros((2, 3)), np.zeros((2, 3)), -1.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        batch_lengths(np.zeros((2, 2)), np.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match="unknown Reeds-Shepp word"):
        solve_word("L+L+", ORIGIN, ORIGIN, 1.0)
    with pytest.raises(ValueError, match="unknown Reeds-Shepp word"):
        solve_word(48, ORIGIN, ORIGIN, 1.0)
    path = shortest_path_for_unicycle(ORIGIN, Pose2D(1.0, 1.0, 0.0), 1.0, 2.0)
    assert path.radius == 0.5
    with pytest.raises(ValueError, match="does not match"):
        path.durations(1.0, 1.0)
