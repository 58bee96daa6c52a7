"""Over-parameterised optimisation of the cubic Cartesian path (section 11.5.5): choose k_i, k_f.

The cubic of section 11.5.3 (see `cartesian_polynomial`) has two free parameters k_i, k_f (nonzero, same sign,
v~(0) = k_i, v~(1) = k_f). Its position is affine in them:
    x(s) = s^3 x_f - (s-1)^3 x_i + alpha_x s^2 (s-1) + beta_x s (s-1)^2,  alpha_x = k_f cos(theta_f) - 3 x_f,
    beta_x = k_i cos(theta_i) + 3 x_i  (same for y),
so a whole batch of (k_i, k_f) is evaluated at once with numpy. Two costs of the chapter:

- "max_min_clearance": maximise the minimum, over dense samples s_m (uniform in [0, 1]), of the signed distance from
  the (point) robot to the nearest obstacle, minus `robot_radius`. Obstacles are `Circle` and `Polygon` (convex or
  not; the signed distance is the distance to the boundary, negative inside, zero on it).
- "min_max_curvature": minimise max_m |kappa(s_m)|, kappa = w~ / v~ from (11.46), (11.47):
  |kappa| = |x' y'' - y' x''| / (x'^2 + y'^2)^(3/2). With obstacles, only members whose clearance exceeds
  `min_clearance` count (the others cost +inf).

Search, numpy only and derivative-free: a log-spaced grid over k_i, k_f in [k_lo, k_hi] (both > 0, or both < 0 with
`backward=True`), then a compass (pattern) search with diagonal moves in (log|k_i|, log|k_f|) from the best few local
minima of the grid. The search only accepts improvements, so the result is never worse than the best grid point.
Work is saved where it cannot change a decision: a candidate's clearance stops being computed once it is known to be
worse than the point it would replace (obstacle by obstacle), polygons are skipped for samples whose distance to a disc
around the polygon already exceeds the path's current minimum, and for "min_max_curvature" the collision check is only
made for candidates whose curvature would be accepted.

When no member of the family is collision-free (best sampled clearance <= `min_clearance`, default 0), or the start or
goal position already is, `NoCollisionFreePath` (a PlanningError) is raised: its message says so and gives the best
clearance found and where. As the chapter notes, the result is optimal only within the cubic family. Clearance is
checked at the samples only: between two samples it can be lower by about half their spacing (the signed distance is
1-Lipschitz), which `OptimisedCubic.clearance_lower_bound` accounts for.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.cartesian_polynomial import CubicPath, PlanningError, plan_cubic
from stack.core.geometry import Pose2D
from stack.core.trajectory import GeometricPath

Array = NDArray[np.float64]
Objective = Literal["max_min_clearance", "min_max_curvature"]
OBJECTIVES: tuple[Objective, ...] = ("max_min_clearance", "min_max_curvature")


@dataclass(frozen=True)
class Circle:
    cx: float
    cy: float
    r: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cx) and math.isfinite(self.cy) and math.isfinite(self.r)) or self.r < 0:
            raise ValueError(f"a circle needs a finite centre and radius r >= 0, got {self}")


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]  # in order (either sense), not repeated at the end; need not be convex

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"a polygon needs at least three finite (x, y) vertices, got {self.vertices}")


Obstacle = Circle | Polygon


def _polygon_distance(p: NDArray[np.complex128], a: NDArray[np.complex128], e: NDArray[np.complex128],
                      inv_e2: Array, b_y: Array, slope: Array) -> Array:
    """Signed distance of the points p, shape (1, N), to the polygon with edges a -> b = a + e, shape (edges, 1)."""
    d = p - a  # (edges, points): from each edge's first vertex to each point
    t = (d * e.conj()).real * inv_e2  # projection on the edge, clamped to the segment
    np.clip(t, 0.0, 1.0, out=t)
    q = d - t * e
    dist = np.sqrt(np.min(q.real**2 + q.imag**2, axis=0))
    # even-odd rule: the ray from the point towards +x crosses the edges that straddle its y (compared exactly, on the
    # raw coordinates) to its right
    py = p.imag
    inside = np.logical_xor.reduce(((a.imag > py) != (b_y > py)) & (d.real < d.imag * slope), axis=0)
    return np.where(inside, -dist, dist)


class ObstacleSet:
    """Obstacles packed into arrays once, so that signed distances of many points are a few numpy operations.

    Points are handled as complex numbers x + i y internally (fewer, larger numpy operations).
    """

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)
        if not all(isinstance(o, Circle | Polygon) for o in self.obstacles):
            raise TypeError("obstacles must be Circle or Polygon")
        self._circle_rows = np.array([i for i, o in enumerate(self.obstacles) if isinstance(o, Circle)], dtype=np.intp)
        self._centres = np.array([complex(o.cx, o.cy) for o in self.obstacles if isinstance(o, Circle)]).reshape(-1, 1)
        self._radii = np.array([o.r for o in self.obstacles if isinstance(o, Circle)], dtype=np.float64).reshape(-1, 1)
        self._polygons: list[tuple[int, NDArray[np.complex128], NDArray[np.complex128], Array, Array, Array]] = []
        self._discs: list[tuple[complex, float]] = []  # a disc around each polygon: centre, radius
        for row, o in enumerate(self.obstacles):
            if isinstance(o, Polygon):
                v = np.asarray(o.vertices, dtype=np.float64)
                a = v[:, 0] + 1j * v[:, 1]
                e = np.roll(a, -1) - a
                e2 = np.abs(e) ** 2
                inv_e2 = np.divide(1.0, e2, out=np.zeros_like(e2), where=e2 > 0)  # degenerate edge: its vertex
                slope = np.divide(e.real, e.imag, out=np.zeros_like(e2), where=e.imag != 0)  # dx/dy along the edge
                col = (a.reshape(-1, 1), e.reshape(-1, 1), inv_e2.reshape(-1, 1), np.roll(v[:, 1], -1).reshape(-1, 1),
                       slope.reshape(-1, 1))
                self._polygons.append((row, *col))
                centre = complex(0.5 * (v[:, 0].min() + v[:, 0].max()), 0.5 * (v[:, 1].min() + v[:, 1].max()))
                self._discs.append((centre, float(np.abs(a - centre).max()) * (1 + 1e-12) + 1e-12))

    def __len__(self) -> int:
        return len(self.obstacles)

    def rows_complex(self, p: NDArray[np.complex128]) -> Array:
        """Signed distances of the points p = x + i y (flattened), shape (number of obstacles, number of points)."""
        p = np.asarray(p, dtype=np.complex128).reshape(1, -1)
        out = np.empty((len(self.obstacles), p.shape[1]))
        if len(self._circle_rows):
            out[self._circle_rows] = np.abs(p - self._centres) - self._radii
        for row, a, e, inv_e2, b_y, slope in self._polygons:
            out[row] = _polygon_distance(p, a, e, inv_e2, b_y, slope)
        return out

    def path_clearance(self, p: NDArray[np.complex128], floor: ArrayLike | None = None) -> Array:
        """Min signed distance along each path, p of shape (paths, samples) as x + i y; +inf without obstacles.

        With `floor` (one value per path, or a scalar), a path is dropped from the remaining, more expensive obstacles
        (circles first, then polygon by polygon) as soon as its partial minimum is <= floor: its returned value is
        then some value <= floor, not necessarily the exact minimum (the caller only needs to know it fails).
        """
        p = np.atleast_2d(np.asarray(p, dtype=np.complex128))
        n_paths, n_samples = p.shape
        out = np.full(n_paths, np.inf)
        if len(self._circle_rows):
            d = np.abs(p.reshape(1, -1) - self._centres) - self._radii
            out = np.min(d.reshape(len(self._circle_rows), n_paths, n_samples), axis=(0, 2))
        fl = None if floor is None else np.broadcast_to(np.asarray(floor, dtype=np.float64), (n_paths,))
        for (_, a, e, inv_e2, b_y, slope), (centre, radius) in zip(self._polygons, self._discs, strict=True):
            alive = np.arange(n_paths) if fl is None else np.flatnonzero(out > fl)
            if not len(alive):
                break
            q = p[alive]
            bound = out[alive]
            if n_samples > 16 and np.isinf(bound).all():
                # no bound yet: exact values at every 8th sample bound the path's minimum from above, to cull with
                coarse = q[:, ::8]
                bound = np.minimum(bound, np.min(_polygon_distance(coarse.reshape(1, -1), a, e, inv_e2, b_y, slope)
                                                 .reshape(coarse.shape), axis=1))
            # the polygon lies in the disc (centre, radius): its signed distance is >= |p - centre| - radius, so only
            # the samples where that bound is below the path's current minimum can change it
            need = np.abs(q - centre) - radius < bound[:, None]
            if not need.any():
                out[alive] = bound
                continue
            values = np.full(q.shape, np.inf)
            values[need] = _polygon_distance(q[need].reshape(1, -1), a, e, inv_e2, b_y, slope)
            out[alive] = np.minimum(bound, np.min(values, axis=1))
        return out

    def each(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Signed distances, shape shape(x) + (number of obstacles,), in the order the obstacles were given."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        return self.rows_complex(x + 1j * y).T.reshape((*x.shape, len(self.obstacles)))

    def clearance(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Signed distance to the nearest obstacle, shape(x); +inf without obstacles."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        if not self.obstacles:
            return np.full(x.shape, np.inf)
        return np.min(self.rows_complex(x + 1j * y), axis=0).reshape(x.shape)


def signed_distance(obstacle: Obstacle, x: ArrayLike, y: ArrayLike) -> Array:
    """Signed distance from the points (x, y) to one obstacle's boundary: > 0 outside, 0 on it, < 0 inside."""
    return ObstacleSet([obstacle]).each(x, y)[..., 0]


def pattern_search(f: Callable[..., Array], x0: ArrayLike, step: float, lower: ArrayLike, upper: ArrayLike,
                   tol: float = 1e-3, max_iter: int = 200, diagonals: bool = True,
                   bounded: bool = False) -> tuple[Array, float, int]:
    """Minimise f over the box [lower, upper] by compass search (with diagonals), from one or several starts at once.

    f maps a batch of points, shape (B, dim), to values, shape (B,) (+inf allowed). x0 is one start, shape (dim,), or
    several, shape (S, dim), searched side by side in the same calls to f. Each iteration evaluates, for every start
    whose step is still >= tol, its 2 dim axis neighbours (and, with `diagonals`, its 2^dim diagonal neighbours) at
    distance `step` (clipped to the box); a start moves to its best neighbour if that is strictly better, else halves
    its step. Stops when every step is < tol or after max_iter iterations. Returns (best x, f(best x), number of points
    evaluated); the result is never worse than the best start.

    With `bounded`, f is called as f(points, bound) with bound[b] the current value of the start that point b belongs
    to; f may return any value >= bound[b] for a point whose true value is >= bound[b] (it cannot be accepted anyway),
    which lets it skip expensive work. The search takes exactly the same steps as with the exact values.
    """
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    x = np.clip(np.atleast_2d(np.asarray(x0, dtype=np.float64)), lo, hi).copy()
    n_starts, dim = x.shape
    eye = np.eye(dim)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * dim, indexing="ij")).reshape(dim, -1).T / math.sqrt(dim)
    directions = np.concatenate([eye, -eye, corners]) if dim > 1 and diagonals else np.concatenate([eye, -eye])
    fx = np.asarray(f(x, np.full(n_starts, np.inf)) if bounded else f(x), dtype=np.float64).copy()
    steps = np.full(n_starts, float(step))
    evaluations = n_starts
    for _ in range(max_iter):
        active = np.flatnonzero(steps >= tol)
        if not len(active):
            break
        candidates = np.clip(x[active, None, :] + steps[active, None, None] * directions, lo, hi)
        flat = candidates.reshape(-1, dim)
        raw = f(flat, np.repeat(fx[active], len(directions))) if bounded else f(flat)
        values = np.asarray(raw, dtype=np.float64).reshape(len(active), -1)
        evaluations += values.size
        best = np.argmin(values, axis=1)
        best_values = values[np.arange(len(active)), best]
        better = best_values < fx[active]
        moved = active[better]
        x[moved] = candidates[better, best[better]]
        fx[moved] = best_values[better]
        steps[active[~better]] *= 0.5
    i = int(np.argmin(fx))
    return x[i], float(fx[i]), evaluations


class CubicFamily:
    """The cubic paths start -> goal for many (k_i, k_f) at once, sampled at s = linspace(0, 1, samples).

    Position, velocity and acceleration are complex, x + i y; each is q0(s) + k_i q_i(s) + k_f q_f(s), i.e. the
    product of the rows [1, k_i, k_f] with a (3, samples) basis, one matrix product per batch.
    """

    def __init__(self, start: Pose2D, goal: Pose2D, samples: int = 101) -> None:
        if samples < 2:
            raise ValueError("need at least two samples")
        s = np.linspace(0.0, 1.0, samples)
        self.s = s
        a, b, c, d = s**3, -((s - 1.0) ** 3), s**2 * (s - 1.0), s * (s - 1.0) ** 2
        da, db, dc, dd = 3 * s**2, -3 * (s - 1.0) ** 2, 3 * s**2 - 2 * s, 3 * s**2 - 4 * s + 1
        dda, ddb, ddc, ddd = 6 * s, -6 * (s - 1.0), 6 * s - 2, 6 * s - 4
        p_i, p_f = complex(start.x, start.y), complex(goal.x, goal.y)
        u_i = complex(math.cos(start.theta), math.sin(start.theta))
        u_f = complex(math.cos(goal.theta), math.sin(goal.theta))

        def split(fa: Array, fb: Array, fc: Array, fd: Array) -> NDArray[np.complex128]:
            # alpha = k_f u_f - 3 p_f, beta = k_i u_i + 3 p_i
            return np.stack([fa * p_f + fb * p_i - 3 * fc * p_f + 3 * fd * p_i, fd * u_i, fc * u_f])

        self._pos = split(a, b, c, d)
        self._vel_acc = np.concatenate([split(da, db, dc, dd), split(dda, ddb, ddc, ddd)], axis=1)

    @staticmethod
    def _rows(k: Array) -> NDArray[np.complex128]:
        k = np.atleast_2d(np.asarray(k, dtype=np.float64))
        rows = np.ones((len(k), 3), dtype=np.complex128)
        rows[:, 1:] = k
        return rows

    def points(self, k: Array) -> NDArray[np.complex128]:
        """x + i y, shape (B, samples), for k of shape (B, 2) = signed (k_i, k_f)."""
        return self._rows(k) @ self._pos

    def positions(self, k: Array) -> tuple[Array, Array]:
        """(x, y), each of shape (B, samples)."""
        p = self.points(k)
        return p.real, p.imag

    def max_curvature(self, k: Array) -> Array:
        """max over the samples of |kappa| = |x' y'' - y' x''| / (x'^2 + y'^2)^(3/2), shape (B,); inf at a cusp."""
        va = self._rows(k) @ self._vel_acc
        m = va.shape[1] // 2
        vx, vy, ax, ay = va[:, :m].real, va[:, :m].imag, va[:, m:].real, va[:, m:].imag
        speed2 = vx * vx + vy * vy
        cross = vx * ay - vy * ax
        with np.errstate(divide="ignore", invalid="ignore"):
            kappa2 = np.max(cross * cross / (speed2 * speed2 * speed2), axis=1)
        return np.sqrt(np.where(np.isnan(kappa2), np.inf, kappa2))  # 0/0 at a stationary sample: a cusp


@dataclass(frozen=True)
class OptimisedCubic:
    k_i: float
    k_f: float
    objective: Objective
    value: float  # the objective: min clearance [m] (maximised) or max |curvature| [1/m] (minimised)
    clearance: float  # sampled min clearance [m] (minus robot_radius); +inf without obstacles
    clearance_lower_bound: float  # clearance minus half the largest distance between consecutive samples
    max_curvature: float  # [1/m]
    cubic: CubicPath
    path: GeometricPath
    evaluations: int  # members of the family evaluated


class NoCollisionFreePath(PlanningError):  # noqa: N818 - named for what it reports, like PlanningError
    """No member of the cubic family clears the obstacles; `best_clearance` and `best_k` say how close it came."""

    def __init__(self, message: str, best_clearance: float, best_k: tuple[float, float] | None) -> None:
        super().__init__(message)
        self.best_clearance = best_clearance
        self.best_k = best_k


def default_k_range(start: Pose2D, goal: Pose2D) -> tuple[float, float]:
    """(0.1 L, 10 L) with L the start-goal distance, or L = 1 m when they coincide."""
    distance = start.distance_to(goal)
    scale = distance if distance > 1e-9 else 1.0
    return 0.1 * scale, 10.0 * scale


def _local_minima(cost: Array, count: int) -> NDArray[np.intp]:
    """Flat indices of up to `count` finite grid points no worse than their 8 neighbours, best first."""
    padded = np.pad(cost, 1, constant_values=np.inf)
    g0, g1 = cost.shape
    neighbours = np.stack([padded[1 + di: 1 + di + g0, 1 + dj: 1 + dj + g1]
                           for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
    flat = np.flatnonzero(((cost <= neighbours.min(axis=0)) & np.isfinite(cost)).ravel())
    return flat[np.argsort(cost.ravel()[flat], kind="stable")][:count]


def optimise_cubic(start: Pose2D, goal: Pose2D, obstacles: Sequence[Obstacle] = (), *,
                   objective: Objective = "max_min_clearance", backward: bool = False,
                   k_range: tuple[float, float] | None = None, grid: int = 9, samples: int = 101,
                   starts: int = 2, tol: float = 1e-2, diagonals: bool = True, min_clearance: float = 0.0,
                   robot_radius: float = 0.0) -> OptimisedCubic:
    """Choose k_i, k_f of the cubic Cartesian path (section 11.5.3) by the criterion `objective` (section 11.5.5).

    k_range = (k_lo, k_hi), 0 < k_lo < k_hi, bounds |k_i| and |k_f| (default `default_k_range`); both k are negative
    when `backward`. `grid` log-spaced values per axis, `samples` values of s in [0, 1] per path; then a pattern search
    in (log|k_i|, log|k_f|), first step the grid spacing, down to a step of `tol` (1e-2: k to about 1 %), from the
    `starts` best local minima of the grid, side by side. `robot_radius` is subtracted from every distance (a disc
    robot); `min_clearance` is the clearance a member must exceed to count as collision-free.

    Returns the chosen k_i, k_f, the objective value, the sampled clearance (+inf without obstacles) and max |kappa|,
    the CubicPath and its GeometricPath (at the same samples, plus any cusps the cubic planner inserts).
    Raises NoCollisionFreePath (a PlanningError) when obstacles are given and no member of the family has
    clearance > min_clearance, saying so and giving the best clearance found (and where); PlanningError for bad
    requests (no obstacles to clear, non-finite poses, bad k_range) or when the cubic planner refuses the chosen member.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if not all(math.isfinite(v) for v in (*start, *goal, min_clearance, robot_radius)) or robot_radius < 0:
        raise PlanningError(f"non-finite start, goal or min_clearance, or a bad robot_radius: {start}, {goal}, "
                            f"{min_clearance}, {robot_radius}")
    field = ObstacleSet(obstacles)
    if objective == "max_min_clearance" and not len(field):
        raise PlanningError("max_min_clearance needs at least one obstacle")
    k_lo, k_hi = default_k_range(start, goal) if k_range is None else k_range
    if not (math.isfinite(k_lo) and math.isfinite(k_hi) and 0 < k_lo < k_hi):
        raise PlanningError(f"k_range must be 0 < k_lo < k_hi (magnitudes; use backward=True for k < 0), got {k_range}")
    if grid < 2:
        raise ValueError("grid needs at least two values per axis")
    sign = -1.0 if backward else 1.0

    if len(field):  # a start or goal inside an obstacle rules out the whole family
        ends = field.each(np.array([start.x, goal.x]), np.array([start.y, goal.y])) - robot_radius
        for name, row in (("start", ends[0]), ("goal", ends[1])):
            j = int(np.argmin(row))
            if row[j] <= min_clearance:
                raise NoCollisionFreePath(
                    f"no collision-free member of the cubic family exists: the {name} position is inside or within "
                    f"{min_clearance} m of obstacle {j} ({field.obstacles[j]}), clearance {row[j]:.6g} m",
                    float(row[j]), None)

    family = CubicFamily(start, goal, samples)
    floor = min_clearance + robot_radius  # on the raw signed distance

    def clearance_of(u: Array, floor_: ArrayLike | None = None) -> Array:
        return field.path_clearance(family.points(sign * np.exp(u)), floor_) - robot_radius

    def cost(u: Array, bound: Array | None = None) -> Array:
        if objective == "max_min_clearance":
            # only -clearance < bound matters, i.e. clearance > -bound: prune paths once they are below
            return -clearance_of(u, None if bound is None else -bound + robot_radius)
        kappa = family.max_curvature(sign * np.exp(u))
        if len(field):
            # collision check (the expensive part) only where the curvature could be accepted
            check = np.flatnonzero(kappa < (np.inf if bound is None else bound))
            if len(check):
                ok = field.path_clearance(family.points(sign * np.exp(u[check])), floor) > floor
                kappa[check[~ok]] = np.inf
            if bound is not None:
                kappa[kappa >= bound] = np.inf
        return kappa

    lo, hi = math.log(k_lo), math.log(k_hi)
    axis = np.linspace(lo, hi, grid)
    U = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    grid_cost = cost(U)
    evaluations = len(U)
    best_u, best_cost = U[int(np.argmin(grid_cost))], float(np.min(grid_cost))
    if math.isfinite(best_cost):
        u0 = U[_local_minima(grid_cost.reshape(grid, grid), max(1, starts))]
        u, fu, n_eval = pattern_search(cost, u0, (hi - lo) / (grid - 1), [lo, lo], [hi, hi], tol,
                                       diagonals=diagonals, bounded=True)
        evaluations += n_eval
        if fu < best_cost:
            best_u, best_cost = u, fu

    k_i, k_f = (float(v) for v in sign * np.exp(best_u))
    best_clearance = float(clearance_of(best_u[None, :])[0]) if len(field) else math.inf
    if (objective == "max_min_clearance" and best_clearance <= min_clearance) or not math.isfinite(best_cost):
        if objective != "max_min_clearance":  # every member collides; report the clearance-best one
            u_all = clearance_of(U)
            best_u = U[int(np.argmax(u_all))]
            best_clearance = float(np.max(u_all))
            k_i, k_f = (float(v) for v in sign * np.exp(best_u))
        raise NoCollisionFreePath(
            f"no collision-free member of the cubic family exists for |k_i|, |k_f| in [{k_lo:.6g}, {k_hi:.6g}] "
            f"({'backward' if backward else 'forward'}): best clearance found {best_clearance:.6g} m "
            f"(<= {min_clearance} m) at k_i = {k_i:.6g}, k_f = {k_f:.6g}. Try the other direction, a wider k_range, "
            f"a via point, or a planner outside this family (chapter 12).",
            best_clearance, (k_i, k_f))

    try:
        cubic = plan_cubic(start, goal, k_i, k_f)
    except PlanningError as exc:  # e.g. the member reverses its motion an odd number of times (cartesian_polynomial)
        raise PlanningError(f"the best member of the cubic family, k_i = {k_i:.6g}, k_f = {k_f:.6g}, is refused: {exc}"
                            ) from exc
    path = cubic.geometric(samples)
    k = np.array([[k_i, k_f]])
    max_kappa = float(family.max_curvature(k)[0])
    half_gap = 0.5 * float(np.max(np.hypot(np.diff(path.x), np.diff(path.y))))
    value = best_clearance if objective == "max_min_clearance" else max_kappa
    return OptimisedCubic(k_i, k_f, objective, value, best_clearance, best_clearance - half_gap, max_kappa,
                          cubic, path, evaluations)
