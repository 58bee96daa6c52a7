"""Over-parameterised optimisation of the cubic Cartesian path (section 11.5.5): choose k_i, k_f.

Maximise the minimum clearance to circles and polygons, or minimise max |kappa| from (11.46), (11.47), over the cubic
family evaluated in numpy batches: a log-spaced grid, then a pattern search; `NoCollisionFreePath` if no member clears.
Derivation: docs/planning.md#path-optimisation
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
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


class _PolygonGeometry:
    """What the distance computations need of one polygon, worked out once per polygon (see `_polygon_geometry`).

    - the edges a -> b = a + e as columns of shape (edges, 1, 1), for `_polygon_distance` (any polygon);
    - a disc (centre, radius) containing the polygon, and for a convex one the radius `inner` of a disc about the same
      centre inside it (0 if unknown): |p - centre| - radius <= signed distance <= |p - centre| - inner;
    - for a convex polygon (`convex`), the affine map p -> [t_j | l_j - t_j | h_j] of `_convex_distance`, per edge j of
      length l_j: t_j the position of the projection of p along the edge from a_j, h_j the signed distance of p to the
      edge's line (> 0 outside).
    """

    __slots__ = ("ax", "ay", "by", "centre", "convex", "ex", "exn", "ey", "eyn", "inner", "n_edges", "radius", "slope",
                 "w", "w0")

    def __init__(self, polygon: Polygon) -> None:
        v = np.asarray(polygon.vertices, dtype=np.float64)
        ax, ay = v[:, 0], v[:, 1]
        ex, ey = np.roll(ax, -1) - ax, np.roll(ay, -1) - ay
        e2 = ex * ex + ey * ey
        inv_e2 = np.divide(1.0, e2, out=np.zeros_like(e2), where=e2 > 0)  # degenerate edge: its vertex
        slope = np.divide(ex, ey, out=np.zeros_like(e2), where=ey != 0)  # dx/dy along the edge
        cols = np.stack([ax, ay, ex, ey, ex * inv_e2, ey * inv_e2, np.roll(ay, -1), slope])[:, :, None, None]
        self.ax, self.ay, self.ex, self.ey, self.exn, self.eyn, self.by, self.slope = cols
        centre = np.array([0.5 * (ax.min() + ax.max()), 0.5 * (ay.min() + ay.max())])
        self.convex = False
        self.inner = 0.0
        keep = e2 > 0  # the convex form needs proper edges: drop repeated vertices
        a, e, l2 = v[keep], np.stack([ex, ey], axis=1)[keep], e2[keep]
        if len(a) >= 3:
            nxt = np.roll(e, -1, axis=0)
            cross = e[:, 0] * nxt[:, 1] - e[:, 1] * nxt[:, 0]
            turn = np.arctan2(cross, (e * nxt).sum(axis=1))  # exterior angle at each vertex
            sense = math.copysign(1.0, float(turn.sum()))
            # convex: every turn in one sense and less than pi, once round in all (no star, no spike, some area)
            if (np.all(cross * sense >= 0) and np.all(np.abs(turn) < math.pi - 1e-9)
                    and abs(abs(float(turn.sum())) - 2 * math.pi) < 1e-9):
                length = np.sqrt(l2)
                along = e / length[:, None]
                normal = sense * np.stack([along[:, 1], -along[:, 0]], axis=1)  # outward
                start, offset = (a * along).sum(axis=1), (a * normal).sum(axis=1)
                self.w = np.concatenate([along, -along, normal])  # (3 edges, 2), with w0: p -> [t | l - t | h]
                self.w0 = np.concatenate([-start, length + start, -offset])[:, None]
                self.n_edges = len(a)
                self.convex = True
                # the mean of the vertices is inside: the disc around it of radius `inner` lies in the polygon
                centre = a.mean(axis=0)
                self.inner = max(float((offset - normal @ centre).min()) * (1 - 1e-12) - 1e-12, 0.0)
        self.centre = centre.reshape(2, 1, 1)
        self.radius = float(np.sqrt(((v - centre) ** 2).sum(axis=1).max())) * (1 + 1e-12) + 1e-12


@lru_cache(maxsize=256)
def _cached_geometry(polygon: Polygon) -> _PolygonGeometry:
    return _PolygonGeometry(polygon)


def _polygon_geometry(polygon: Polygon) -> _PolygonGeometry:
    try:
        return _cached_geometry(polygon)
    except TypeError:  # vertices given as lists: not hashable
        return _PolygonGeometry(polygon)


def _polygon_distance(px: Array, py: Array, g: _PolygonGeometry) -> Array:
    """Signed distances of the points (px, py), two arrays of one 2-D shape, to the polygon g (negative inside)."""
    dx = px - g.ax  # (edges, *shape): from each edge's first vertex to each point
    dy = py - g.ay
    t = dx * g.exn  # projection on the edge, clamped to the segment
    t += dy * g.eyn
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    q = t * g.ex
    np.subtract(dx, q, out=q)
    q *= q
    t *= g.ey
    np.subtract(dy, t, out=t)
    t *= t
    q += t
    d = np.sqrt(q.min(axis=0))
    # even-odd rule: the ray from the point towards +x crosses the edges that straddle its y (compared exactly, on the
    # raw coordinates) to its right
    crossing = (g.ay > py) != (g.by > py)
    crossing &= dx < dy * g.slope
    np.negative(d, out=d, where=np.logical_xor.reduce(crossing, axis=0))
    return d


def _polygon_distance_1d(px: Array, py: Array, g: _PolygonGeometry) -> Array:
    """`_polygon_distance` of 1-D point arrays."""
    return _polygon_distance(px[None], py[None], g)[0]


def _convex_distance(px: Array, py: Array, g: _PolygonGeometry) -> Array:
    """Signed distances of the points (px, py), 1-D, to the convex polygon g, by one matrix product.

    The squared distance to edge j is h_j^2 + (the part of t_j outside [0, l_j])^2, and a point is inside when h_j < 0
    for every edge, at distance -max h_j from the boundary. Arrays are (edges, points): reductions run over axis 0.
    """
    rows = g.w @ np.stack([px, py])
    rows += g.w0
    n = g.n_edges
    beyond = np.minimum(rows[:n], rows[n:2 * n])  # < 0 past either end of the edge
    np.minimum(beyond, 0.0, out=beyond)
    beyond *= beyond
    across = rows[2 * n:]
    deepest = across.max(axis=0)
    across *= across
    across += beyond
    return np.where(deepest < 0.0, deepest, np.sqrt(across.min(axis=0)))


def _distance(g: _PolygonGeometry) -> Callable[[Array, Array, _PolygonGeometry], Array]:
    return _convex_distance if g.convex else _polygon_distance_1d


def _minimum_below(near: Array, bound: Array, x: Array, y: Array, g: _PolygonGeometry) -> Array:
    """Per path, the min signed distance to g over the samples whose lower bound |p - centre| - radius is below
    `bound` (`near` holds |p - centre|^2); +inf where there is none. Exact where < bound, else the minimum >= bound."""
    reach = bound + g.radius
    need = near < np.where(reach > 0.0, reach * reach, -1.0)[:, None]
    if not need.any():
        return np.full(len(bound), np.inf)
    values = np.full(need.shape, np.inf)
    values[need] = _distance(g)(x[need], y[need], g)
    return values.min(axis=1)


def _polygon_minimum(near: Array, out: Array, x: Array, y: Array, g: _PolygonGeometry) -> Array:
    """min(out, the min signed distance to g) per path, exactly."""
    if g.inner > 0.5 * g.radius:  # round enough: the inner disc bounds the minimum from above, at the nearest sample
        bound = np.minimum(out, np.sqrt(near.min(axis=1)) - g.inner)
    else:  # the exact value at the sample nearest the centre does
        probe = near.argmin(axis=1)
        path = np.arange(len(out))
        bound = np.minimum(out, _distance(g)(x[path, probe], y[path, probe], g))
    return np.minimum(bound, _minimum_below(near, bound, x, y, g))


class ObstacleSet:
    """Obstacles packed into arrays once, so that signed distances of many points are a few numpy operations."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)
        if not all(isinstance(o, Circle | Polygon) for o in self.obstacles):
            raise TypeError("obstacles must be Circle or Polygon")
        circles = [(row, o) for row, o in enumerate(self.obstacles) if isinstance(o, Circle)]
        self._circle_rows = np.array([row for row, _ in circles], dtype=np.intp)
        c = np.array([(o.cx, o.cy, o.r) for _, o in circles], dtype=np.float64).reshape(-1, 3, 1, 1)
        self._cx, self._cy, self._r = c[:, 0], c[:, 1], c[:, 2]  # (circles, 1, 1)
        self._polygons = [(row, _polygon_geometry(o)) for row, o in enumerate(self.obstacles) if isinstance(o, Polygon)]

    def __len__(self) -> int:
        return len(self.obstacles)

    def _rows(self, px: Array, py: Array) -> Array:
        """Signed distances of the points, px and py of shape (1, N), shape (number of obstacles, N)."""
        out = np.empty((len(self.obstacles), px.shape[1]))
        if len(self._circle_rows):
            out[self._circle_rows] = (np.hypot(px - self._cx, py - self._cy) - self._r)[:, 0]
        for row, g in self._polygons:
            out[row] = _distance(g)(px[0], py[0], g)
        return out

    def rows_complex(self, p: NDArray[np.complex128]) -> Array:
        """Signed distances of the points p = x + i y (flattened), shape (number of obstacles, number of points)."""
        p = np.asarray(p, dtype=np.complex128).reshape(1, -1)
        return self._rows(p.real, p.imag)

    def path_clearance(self, p: NDArray[np.complex128], floor: ArrayLike | None = None) -> Array:
        """Min signed distance along each path, p of shape (paths, samples) as x + i y; +inf without obstacles.

        With `floor` (one value per path, or a scalar), a path is dropped from the remaining, more expensive work
        (circles first, then polygon by polygon) as soon as its partial minimum is known to be <= floor: its returned
        value is then some value <= floor, not necessarily the exact minimum (the caller only needs to know it fails).
        """
        p = np.atleast_2d(np.asarray(p, dtype=np.complex128))
        return self.path_clearance_xy(p.real, p.imag, floor)

    def path_clearance_xy(self, x: Array, y: Array, floor: ArrayLike | None = None) -> Array:
        """`path_clearance` of the paths with coordinates x, y, both of shape (paths, samples)."""
        return self._clearance(x, y, None if floor is None else np.asarray(floor, dtype=np.float64), True)

    def paths_clear(self, x: Array, y: Array, floor: float) -> NDArray[np.bool_]:
        """Whether each path's clearance exceeds `floor`, x and y of shape (paths, samples). Cheaper than comparing
        `path_clearance_xy`: a path's exact minimum is not needed once it is known to be above the floor."""
        return self._clearance(x, y, np.asarray(floor, dtype=np.float64), False) > floor

    def _clearance(self, x: Array, y: Array, floor: Array | None, exact: bool) -> Array:
        """`path_clearance_xy`; without `exact`, a path above its floor may get any value above it."""
        n_paths = x.shape[0]
        if len(self._circle_rows):
            dx = x - self._cx  # (circles, paths, samples); squared distances, one square root per path and circle
            dx *= dx
            dy = y - self._cy
            dy *= dy
            dx += dy
            out = np.min(np.sqrt(dx.min(axis=2)) - self._r[:, 0], axis=0)
        else:
            out = np.full(n_paths, np.inf)
        for _, g in self._polygons:
            # squared distances to the centre of the disc around the polygon: its signed distance is at least
            # |p - centre| - radius, so only the samples where that is below a path's current bound can lower it
            cx, cy = g.centre
            near = x - cx
            near *= near
            dy = y - cy
            dy *= dy
            near += dy
            if floor is None:
                out = _polygon_minimum(near, out, x, y, g)
                continue
            # with a floor: the paths at or below it are done; for the others, the samples whose lower bound is below
            # the floor plus some slack are enough, unless the path's minimum is above that as well
            alive = out > floor
            target = np.maximum(0.95 * floor, 1.05 * floor) + 0.05 * g.radius  # floor + 5 % (-inf stays -inf)
            bound = np.where(alive, np.minimum(out, target), -np.inf)
            minimum = _minimum_below(near, bound, x, y, g)
            above = alive & (minimum >= bound) & (bound < out)  # polygon's minimum >= floor + slack: not known yet
            np.minimum(out, minimum, out=out)
            if exact and above.any():
                rows = np.flatnonzero(above)
                out[rows] = _polygon_minimum(near[rows], out[rows], x[rows], y[rows], g)
        return out

    def each(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Signed distances, shape shape(x) + (number of obstacles,), in the order the obstacles were given."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        return self._rows(x.reshape(1, -1), y.reshape(1, -1)).T.reshape((*x.shape, len(self.obstacles)))

    def clearance(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Signed distance to the nearest obstacle, shape(x); +inf without obstacles."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        if not self.obstacles:
            return np.full(x.shape, np.inf)
        return np.min(self._rows(x.reshape(1, -1), y.reshape(1, -1)), axis=0).reshape(x.shape)


def signed_distance(obstacle: Obstacle, x: ArrayLike, y: ArrayLike) -> Array:
    """Signed distance from the points (x, y) to one obstacle's boundary: > 0 outside, 0 on it, < 0 inside."""
    return ObstacleSet([obstacle]).each(x, y)[..., 0]


# extrapolations x + m (x - x_1), m = 1, 2, 4, of the last move and x + m (x - x_2), m = 1, 2, of the last two
_REACH = ((1.0, 2.0, 4.0), (1.0, 2.0))
_N_EXTRA = sum(len(r) for r in _REACH)  # extrapolations per stretching start


@lru_cache(maxsize=8)
def _directions(dim: int, diagonals: bool) -> Array:
    """The 2 dim axis directions, then (with `diagonals`, for dim > 1) the 2^dim diagonal ones, of unit length."""
    eye = np.eye(dim)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * dim, indexing="ij")).reshape(dim, -1).T / math.sqrt(dim)
    directions = np.concatenate([eye, -eye, corners]) if dim > 1 and diagonals else np.concatenate([eye, -eye])
    directions.setflags(write=False)
    return directions


_Extrapolated = dict[int, tuple[float, list[float]]]  # per row of `active`: its best extrapolation's value and point


class _PatternSearch:
    """`pattern_search` in progress: the few starts' bookkeeping in plain Python; numpy builds and evaluates each call's
    batch. Every list is per start."""

    def __init__(self, f: Callable[..., Array], x: Array, value: list[float], step: float, lo: Array, hi: Array,
                 tol: float, max_iter: int, diagonals: bool, bounded: bool, extrapolate: bool, lookahead: int) -> None:
        self.f, self.lo, self.hi, self.tol, self.max_iter = f, lo, hi, tol, max_iter
        self.bounded, self.extrapolate, self.lookahead = bounded, extrapolate, lookahead
        n_starts, dim = x.shape
        self.directions = _directions(dim, diagonals)
        self.low, self.high = np.broadcast_to(lo, (dim,)).tolist(), np.broadcast_to(hi, (dim,)).tolist()
        self.position = x.tolist()
        self.value = value
        self.steps = [float(step)] * n_starts
        self.iterations = [0] * n_starts
        self.streak = [0] * n_starts  # moves since the last failure
        self.back = [(p, p) for p in self.position]  # positions one and two moves back
        self.quarter = 0.25 * float(step)

    def active(self) -> list[int]:
        """The starts whose step is still >= tol and that have iterations left."""
        return [i for i in range(len(self.steps)) if self.steps[i] >= self.tol and self.iterations[i] < self.max_iter]

    def call(self, active: list[int]) -> int:
        """The next iterations of the active starts (one, or more with `lookahead`) in one call of f; returns the
        number of points evaluated."""
        counts, candidates = self._neighbours(active)
        stretch, extra = self._extrapolations(active)
        values = self._evaluate(candidates, extra, active, stretch, counts)
        best, best_value, extras = self._best_moves(values, len(candidates), stretch, extra)
        self._advance(active, counts, candidates, best, best_value, extras)
        return len(values)

    def best(self) -> tuple[Array, float]:
        i = min(range(len(self.value)), key=self.value.__getitem__)
        return np.array(self.position[i]), float(self.value[i])

    def _neighbours(self, active: list[int]) -> tuple[list[int], Array]:
        """Per active start, the number of iterations this call covers (its current step, then halved ones down to tol
        while iterations are left), and every row's neighbours, clipped to the box: shape (rows, directions, dim)."""
        counts, centres, sizes = [], [], []
        for i in active:
            n, h = 1, self.steps[i]
            centres.append(self.position[i])
            sizes.append(h)
            while n <= self.lookahead and n < self.max_iter - self.iterations[i] and h * 0.5 >= self.tol:
                n, h = n + 1, h * 0.5
                centres.append(self.position[i])
                sizes.append(h)
            counts.append(n)
        candidates = np.array(centres)[:, None, :] + np.array(sizes)[:, None, None] * self.directions
        if any(self.position[i][d] - self.steps[i] < self.low[d] or self.position[i][d] + self.steps[i] > self.high[d]
               for i in active for d in range(len(self.low))):  # else every neighbour is inside the box
            np.maximum(candidates, self.lo, out=candidates)  # clipped to the box, as np.clip
            np.minimum(candidates, self.hi, out=candidates)
        return counts, candidates

    def _extrapolations(self, active: list[int]) -> tuple[list[int], list[list[float]]]:
        """The rows of `active` that have moved twice in a row at a step <= 1/4 of the first one (with `extrapolate`),
        and their `_N_EXTRA` extrapolations each, clipped to the box (a handful of points: plain Python)."""
        if not self.extrapolate:
            return [], []
        stretch = [j for j, i in enumerate(active) if self.streak[i] >= 2 and self.steps[i] <= self.quarter]
        extra: list[list[float]] = []
        for j in stretch:
            i = active[j]
            extra += [[min(max(c + m * (c - b), self.low[d]), self.high[d])
                       for d, (c, b) in enumerate(zip(self.position[i], past, strict=True))]
                      for past, reach in zip(self.back[i], _REACH, strict=True) for m in reach]
        return stretch, extra

    def _evaluate(self, candidates: Array, extra: list[list[float]], active: list[int], stretch: list[int],
                  counts: list[int]) -> Array:
        """f at the neighbours, then the extrapolations; when `bounded`, with the value of each point's start."""
        batch = candidates.reshape(-1, candidates.shape[-1])
        if extra:
            batch = np.concatenate([batch, np.array(extra)])
        if not self.bounded:
            return np.asarray(self.f(batch), dtype=np.float64)
        per_start = [self.value[i] for i in active] + [self.value[active[j]] for j in stretch]
        width = [n * len(self.directions) for n in counts] + [_N_EXTRA] * len(stretch)
        return np.asarray(self.f(batch, np.repeat(per_start, width)), dtype=np.float64)

    def _best_moves(self, values: Array, n_rows: int, stretch: list[int], extra: list[list[float]]
                    ) -> tuple[list[int], list[float], _Extrapolated]:
        """Per row of neighbours its best direction and value; per stretching row of `active` its best extrapolation."""
        n_dir = len(self.directions)
        best = values[:n_rows * n_dir].reshape(n_rows, n_dir).argmin(axis=1).tolist()
        listed = values.tolist()
        best_value = [listed[r * n_dir + b] for r, b in enumerate(best)]
        extras: _Extrapolated = {}
        if extra:
            tried = listed[n_rows * n_dir:]
            for r, j in enumerate(stretch):
                mine = tried[r * _N_EXTRA:(r + 1) * _N_EXTRA]
                v = min(mine)
                extras[j] = (v, extra[r * _N_EXTRA + mine.index(v)])
        return best, best_value, extras

    def _advance(self, active: list[int], counts: list[int], candidates: Array, best: list[int],
                 best_value: list[float], extras: _Extrapolated) -> None:
        """Per active start, the iterations this call covers, in order, until a move: to the best candidate if it is
        strictly better, else the step halves."""
        row = 0
        for j, i in enumerate(active):
            for level in range(counts[j]):
                self.iterations[i] += 1
                r = row + level
                v, here = best_value[r], None
                if level == 0 and j in extras and extras[j][0] < v:  # the neighbours first on ties
                    v, here = extras[j]
                if v < self.value[i]:
                    self.back[i] = (self.position[i], self.back[i][0])
                    self.position[i] = candidates[r, best[r]].tolist() if here is None else here
                    self.value[i] = v
                    self.streak[i] += 1
                    break
                self.steps[i] *= 0.5
                self.streak[i] = 0
            row += counts[j]


def pattern_search(f: Callable[..., Array], x0: ArrayLike, step: float, lower: ArrayLike, upper: ArrayLike,
                   tol: float = 1e-3, max_iter: int = 200, diagonals: bool = True,
                   bounded: bool = False, extrapolate: bool = False, lookahead: int = 0,
                   values0: ArrayLike | None = None) -> tuple[Array, float, int]:
    """Minimise f over the box [lower, upper] by compass search (with diagonals), from one or several starts at once.

    f maps a batch of points, shape (B, dim), to values, shape (B,) (+inf allowed). x0 is one start, shape (dim,), or
    several, shape (S, dim), searched side by side in the same calls to f. Each iteration evaluates, for every start
    whose step is still >= tol, its 2 dim axis neighbours (and, with `diagonals`, its 2^dim diagonal neighbours) at
    distance `step` (clipped to the box); a start moves to its best neighbour if that is strictly better, else halves
    its step. Stops when every step is < tol or after max_iter iterations. Returns (best x, f(best x), number of points
    evaluated); the result is never worse than the best start.

    With `extrapolate`, a start that has moved twice in a row at a step <= 1/4 of the first one also tries, in the
    same batch, the extrapolations of its progress x + m (x - x_1), m = 1, 2, 4, and x + m (x - x_2), m = 1, 2 (x_1,
    x_2 its positions one and two moves back, clipped to the box), and moves to the best of all its candidates (the
    neighbours first on ties) if that is strictly better: a curved valley or a ridge of a max-type function, which the
    compass directions climb in small zig-zags, is followed in longer strides. Until then the search is the plain one.

    `lookahead` > 0 evaluates, in the same call to f, the neighbours at the next `lookahead` halved steps as well (what
    the next iterations evaluate if this one fails): the iterations that fail then cost no call of their own. The search
    takes exactly the same steps as without; only more points are evaluated.

    With `bounded`, f is called as f(points, bound) with bound[b] the current value of the start that point b belongs
    to; f may return any value >= bound[b] for a point whose true value is >= bound[b] (it cannot be accepted anyway),
    which lets it skip expensive work. The search takes exactly the same steps as with the exact values.

    `values0`, if given, are f at x0 (x0 inside the box), which are then not evaluated again.
    """
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    x = np.clip(np.atleast_2d(np.asarray(x0, dtype=np.float64)), lo, hi)
    n_starts = len(x)
    evaluations = 0 if values0 is not None else n_starts
    if values0 is None:
        values0 = f(x, np.full(n_starts, np.inf)) if bounded else f(x)
    value = np.asarray(values0, dtype=np.float64).reshape(n_starts).tolist()
    search = _PatternSearch(f, x, value, step, lo, hi, tol, max_iter, diagonals, bounded, extrapolate, lookahead)
    while active := search.active():
        evaluations += search.call(active)
    best, best_value = search.best()
    return best, best_value, evaluations


@lru_cache(maxsize=16)
def _s_basis(samples: int) -> tuple[Array, Array, Array]:
    """s = linspace(0, 1, samples) and what turns the cubic's coefficients into samples, read-only: rows
    (s^3, s^2, s, 1) for x, then for y; columns [x | y] of the positions, [x' | y' | x'' | y''] of the derivatives."""
    s = np.linspace(0.0, 1.0, samples)
    one, zero = np.ones(samples), np.zeros(samples)
    value = np.array([s**3, s**2, s, one])
    first = np.array([3 * s**2, 2 * s, one, zero])
    second = np.array([6 * s, 2 * one, zero, zero])
    nothing = np.zeros((4, samples))
    position = np.block([[value, nothing], [nothing, value]])
    derivatives = np.block([[first, nothing, second, nothing], [nothing, first, nothing, second]])
    for a in (s, position, derivatives):
        a.setflags(write=False)
    return s, position, derivatives


def _coefficients(p0: float, p1: float, alpha: float, beta: float) -> tuple[float, float, float, float]:
    """(a3, a2, a1, a0) of s^3 p1 - (s-1)^3 p0 + alpha s^2 (s-1) + beta s (s-1)^2, as `CubicPath` expands it."""
    return p1 - p0 + alpha + beta, 3.0 * p0 - alpha - 2.0 * beta, -3.0 * p0 + beta, p0


class CubicFamily:
    """The cubic paths start -> goal for many (k_i, k_f) at once, sampled at s = linspace(0, 1, samples).

    Position, velocity and acceleration are each q0(s) + k_i q_i(s) + k_f q_f(s) (the cubic is affine in k_i, k_f):
    one matrix product of the rows (1, k_i, k_f) (`rows`) with a (3, ...) basis per batch.
    """

    def __init__(self, start: Pose2D, goal: Pose2D, samples: int = 101) -> None:
        if samples < 2:
            raise ValueError("need at least two samples")
        s, position, derivatives = _s_basis(samples)
        self.s = s
        self.samples = samples
        # the cubic's coefficients (alpha = k_f u_f - 3 p_f, beta = k_i u_i + 3 p_i) for x, then y: the part without k,
        # then the parts proportional to k_i and to k_f
        ui, uf = (math.cos(start.theta), math.sin(start.theta)), (math.cos(goal.theta), math.sin(goal.theta))
        weights = np.array([_coefficients(start.x, goal.x, -3.0 * goal.x, 3.0 * start.x)
                            + _coefficients(start.y, goal.y, -3.0 * goal.y, 3.0 * start.y),
                            _coefficients(0.0, 0.0, 0.0, ui[0]) + _coefficients(0.0, 0.0, 0.0, ui[1]),
                            _coefficients(0.0, 0.0, uf[0], 0.0) + _coefficients(0.0, 0.0, uf[1], 0.0)])
        pos, vel_acc = weights @ position, weights @ derivatives  # [x | y], [x' | y' | x'' | y'']
        self._pos, self._vel_acc = pos, vel_acc  # rows: the part without k, the parts times k_i, k_f
        self._ends = ((start.x, goal.x, ui[0], uf[0]), (start.y, goal.y, ui[1], uf[1]))

    @staticmethod
    def rows(k: Array) -> Array:
        """(1, k_i, k_f) per member, shape (B, 3), for k of shape (B, 2) = signed (k_i, k_f)."""
        k = np.asarray(k, dtype=np.float64).reshape(-1, 2)
        rows = np.empty((len(k), 3))
        rows[:, 0] = 1.0
        rows[:, 1:] = k
        return rows

    @staticmethod
    def log_rows(u: Array, backward: bool = False) -> Array:
        """`rows` of the members at u = (log|k_i|, log|k_f|), shape (B, 2): k = exp(u), negative when `backward`."""
        k = np.exp(u)
        if backward:
            np.negative(k, out=k)
        return CubicFamily.rows(k)

    def positions_of_rows(self, rows: Array) -> tuple[Array, Array]:
        """`positions` of the members given by their `rows` (built once by a caller that needs them again)."""
        xy = rows @ self._pos
        return xy[:, :self.samples], xy[:, self.samples:]

    def _derivatives(self, rows: Array) -> tuple[Array, Array, Array, Array]:
        va = rows @ self._vel_acc
        m = self.samples
        return va[:, :m], va[:, m:2 * m], va[:, 2 * m:3 * m], va[:, 3 * m:]

    def positions(self, k: Array) -> tuple[Array, Array]:
        """(x, y), each of shape (B, samples), for k of shape (B, 2) = signed (k_i, k_f)."""
        return self.positions_of_rows(self.rows(k))

    def points(self, k: Array) -> NDArray[np.complex128]:
        """x + i y, shape (B, samples), for k of shape (B, 2) = signed (k_i, k_f)."""
        x, y = self.positions(k)
        return x + 1j * y

    def derivatives(self, k: Array) -> tuple[Array, Array, Array, Array]:
        """(x', y', x'', y''), each of shape (B, samples), for k of shape (B, 2) = signed (k_i, k_f)."""
        return self._derivatives(self.rows(k))

    def max_curvature_of_rows(self, rows: Array) -> Array:
        """`max_curvature` of the members given by their `rows`, faster, with numpy's division warnings left to the
        caller."""
        vx, vy, ax, ay = self._derivatives(rows)
        cross = vx * ay
        cross -= vy * ax
        speed2 = vx * vx
        speed2 += vy * vy
        cube = speed2 * speed2
        cube *= speed2
        cross *= cross
        cross /= cube
        kappa = np.sqrt(cross.max(axis=1))
        return np.fmin(kappa, np.inf, out=kappa)  # nan (0/0 at a stationary sample: a cusp) -> inf

    def max_curvature(self, k: Array) -> Array:
        """max over the samples of |kappa| = |x' y'' - y' x''| / (x'^2 + y'^2)^(3/2), shape (B,); inf at a cusp.

        Computed as `plan_cubic(...).geometric_inputs` computes |w~ / v~| (11.46), (11.47), operation for operation;
        the search uses the faster `max_curvature_of_rows` of the same value.
        """
        k = np.asarray(k, dtype=np.float64).reshape(-1, 2)
        k_i, k_f = k[:, :1], k[:, 1:]
        s = self.s
        derivatives = []
        for p0, p1, u_i, u_f in self._ends:
            alpha, beta = k_f * u_f - 3 * p1, k_i * u_i + 3 * p0
            a3, a2, a1 = p1 - p0 + alpha + beta, 3.0 * p0 - alpha - 2.0 * beta, -3.0 * p0 + beta
            derivatives.append(((3.0 * a3 * s + 2.0 * a2) * s + a1, 6.0 * a3 * s + 2.0 * a2))
        (dx, ddx), (dy, ddy) = derivatives
        speed2 = dx * dx + dy * dy
        with np.errstate(divide="ignore", invalid="ignore"):
            kappa = np.max(np.abs((ddy * dx - ddx * dy) / speed2 / np.sqrt(speed2)), axis=1)
        kappa[np.isnan(kappa)] = np.inf  # 0/0 at a stationary sample: a cusp
        return kappa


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
    g0, g1 = cost.shape
    padded = np.full((g0 + 2, g1 + 2), np.inf)
    padded[1:-1, 1:-1] = cost
    rows = np.minimum(padded[:, :-2], padded[:, 2:])
    np.minimum(rows, padded[:, 1:-1], out=rows)
    block = np.minimum(rows[:-2], rows[2:])  # min over each 3 x 3 block, the point included
    np.minimum(block, rows[1:-1], out=block)
    flat = np.flatnonzero((cost <= block) & np.isfinite(cost)).tolist()
    values = cost.ravel().tolist()
    return np.array(sorted(flat, key=values.__getitem__)[:count], dtype=np.intp)  # a stable sort


@dataclass(frozen=True)
class _CubicCost:
    """The cost `pattern_search` minimises over u = (log|k_i|, log|k_f|): -clearance or max |kappa| of the members."""

    family: CubicFamily
    field: ObstacleSet
    objective: Objective
    backward: bool
    robot_radius: float
    floor: float  # min_clearance + robot_radius: the floor on the raw signed distance

    def members(self, u: Array) -> Array:
        return self.family.log_rows(u, self.backward)

    def signed_k(self, u: Array) -> tuple[float, float]:
        """(k_i, k_f) of the member at u, shape (2,)."""
        rows = self.members(u[None, :])
        return float(rows[0, 1]), float(rows[0, 2])

    def clearance(self, u: Array) -> Array:
        return self.field.path_clearance_xy(*self.family.positions_of_rows(self.members(u))) - self.robot_radius

    def __call__(self, u: Array, bound: Array | None = None) -> Array:
        """The cost at the points u, shape (B, 2); with `bound` (see `pattern_search`), any value >= bound where the
        cost is."""
        if self.objective == "max_min_clearance":
            return self._negative_clearance(u, bound)
        return self._curvature(u, bound)

    def _negative_clearance(self, u: Array, bound: Array | None) -> Array:
        # only -clearance < bound matters, i.e. clearance > -bound: prune paths once they are below
        x, y = self.family.positions_of_rows(self.members(u))
        floor = None if bound is None else self.robot_radius - bound
        return self.robot_radius - self.field.path_clearance_xy(x, y, floor)

    def _curvature(self, u: Array, bound: Array | None) -> Array:
        """max |kappa|, +inf for the members that do not clear the floor."""
        rows = self.members(u)
        kappa = self.family.max_curvature_of_rows(rows)
        if len(self.field):
            # collision check (the expensive part) only where the curvature could be accepted
            check = np.flatnonzero(kappa < bound) if bound is not None else np.arange(len(kappa))
            if len(check):
                ok = self.field.paths_clear(*self.family.positions_of_rows(rows[check]), self.floor)
                kappa[check[~ok]] = np.inf
            if bound is not None:
                kappa[kappa >= bound] = np.inf
        return kappa


def _checked_request(start: Pose2D, goal: Pose2D, obstacles: Sequence[Obstacle], objective: Objective,
                     k_range: tuple[float, float] | None, grid: int, min_clearance: float, robot_radius: float
                     ) -> tuple[ObstacleSet, float, float]:
    """The obstacles packed and the k range (k_lo, k_hi) of a valid request; raises for a bad one."""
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
    return field, k_lo, k_hi


def _check_ends(field: ObstacleSet, start: Pose2D, goal: Pose2D, min_clearance: float, robot_radius: float) -> None:
    """Raise NoCollisionFreePath if the start or goal position is within min_clearance of an obstacle: every member
    of the family goes through both, so none can clear it."""
    ends = field.each(np.array([start.x, goal.x]), np.array([start.y, goal.y])) - robot_radius
    for name, row in (("start", ends[0]), ("goal", ends[1])):
        j = int(np.argmin(row))
        if row[j] <= min_clearance:
            raise NoCollisionFreePath(
                f"no collision-free member of the cubic family exists: the {name} position is inside or within "
                f"{min_clearance} m of obstacle {j} ({field.obstacles[j]}), clearance {row[j]:.6g} m",
                float(row[j]), None)


def _log_grid(lo: float, hi: float, grid: int) -> Array:
    """The grid x grid points (log|k_i|, log|k_f|) of [lo, hi]^2, shape (grid^2, 2), log|k_i| varying slowest."""
    axis = np.arange(grid, dtype=np.float64) * ((hi - lo) / (grid - 1))  # np.linspace(lo, hi, grid), operation for
    axis += lo  # operation, without its overhead
    axis[-1] = hi
    cells = np.empty((grid, grid, 2))
    cells[:, :, 0] = axis[:, None]
    cells[:, :, 1] = axis[None, :]
    return cells.reshape(-1, 2)


def _minimise(cost: _CubicCost, U: Array, lo: float, hi: float, grid: int, starts: int, tol: float, diagonals: bool
              ) -> tuple[Array, float, int]:
    """The best point of the grid U (`_log_grid(lo, hi, grid)`), improved by a pattern search from the grid's `starts`
    best local minima; its cost and the number of members evaluated."""
    grid_cost = cost(U)
    evaluations = len(U)
    best_u, best_cost = U[int(np.argmin(grid_cost))], float(np.min(grid_cost))
    if math.isfinite(best_cost):
        first = _local_minima(grid_cost.reshape(grid, grid), max(1, starts))
        u, fu, n_eval = pattern_search(cost, U[first], (hi - lo) / (grid - 1), [lo, lo], [hi, hi], tol,
                                       diagonals=diagonals, bounded=bool(len(cost.field)), extrapolate=True,
                                       lookahead=2, values0=grid_cost[first])
        evaluations += n_eval
        if fu < best_cost:
            best_u, best_cost = u, fu
    return best_u, best_cost, evaluations


def _best_clearance(cost: _CubicCost, best_u: Array, best_cost: float) -> float:
    """The sampled clearance of the member at best_u (+inf without obstacles)."""
    if not len(cost.field):
        return math.inf
    if cost.objective == "max_min_clearance":
        return -best_cost  # exact: the grid is evaluated without a floor, accepted moves beat theirs
    return float(cost.clearance(best_u[None, :])[0])


def _raise_if_infeasible(cost: _CubicCost, U: Array, best_u: Array, best_cost: float, best_clearance: float,
                         min_clearance: float, k_range: tuple[float, float]) -> None:
    """Raise NoCollisionFreePath when the best member found does not clear the obstacles, with the clearance-best
    member (of the grid U, for the curvature objective) in the message."""
    clearing = cost.objective == "max_min_clearance"
    if math.isfinite(best_cost) and not (clearing and best_clearance <= min_clearance):
        return
    if not clearing:  # every member collides; report the clearance-best one
        u_all = cost.clearance(U)
        best_u = U[int(np.argmax(u_all))]
        best_clearance = float(np.max(u_all))
    k_i, k_f = cost.signed_k(best_u)
    raise NoCollisionFreePath(
        f"no collision-free member of the cubic family exists for |k_i|, |k_f| in [{k_range[0]:.6g}, {k_range[1]:.6g}] "
        f"({'backward' if cost.backward else 'forward'}): best clearance found {best_clearance:.6g} m "
        f"(<= {min_clearance} m) at k_i = {k_i:.6g}, k_f = {k_f:.6g}. Try the other direction, a wider "
        f"k_range, a via point, or a planner outside this family (chapter 12).",
        best_clearance, (k_i, k_f))


def _optimised(cost: _CubicCost, start: Pose2D, goal: Pose2D, k: tuple[float, float], best_clearance: float,
               evaluations: int) -> OptimisedCubic:
    """The chosen member k = (k_i, k_f) as the cubic planner plans it, with its objective, clearance and curvature."""
    k_i, k_f = k
    try:
        cubic = plan_cubic(start, goal, k_i, k_f)
    except PlanningError as exc:  # e.g. the member reverses its motion an odd number of times (cartesian_polynomial)
        raise PlanningError(f"the best member of the cubic family, k_i = {k_i:.6g}, k_f = {k_f:.6g}, is refused: {exc}"
                            ) from exc
    path = cubic.geometric(cost.family.samples)
    # max |kappa| = |w~ / v~| (11.46), (11.47) at the samples, as the cubic planner gives them; at a cusp (v~ = 0) or
    # where the path would need one, from the family's samples instead (inf at a stationary sample)
    with np.errstate(divide="ignore", invalid="ignore"):
        max_kappa = float(np.max(np.abs(path.w / path.v)))
    if cubic.stationary or not math.isfinite(max_kappa):
        max_kappa = float(cost.family.max_curvature(np.array([k]))[0])
    half_gap = 0.5 * float(np.hypot(path.x[1:] - path.x[:-1], path.y[1:] - path.y[:-1]).max())
    value = best_clearance if cost.objective == "max_min_clearance" else max_kappa
    return OptimisedCubic(k_i, k_f, cost.objective, value, best_clearance, best_clearance - half_gap, max_kappa,
                          cubic, path, evaluations)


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
    field, k_lo, k_hi = _checked_request(start, goal, obstacles, objective, k_range, grid, min_clearance, robot_radius)
    if len(field):  # a start or goal inside an obstacle rules out the whole family
        _check_ends(field, start, goal, min_clearance, robot_radius)
    cost = _CubicCost(CubicFamily(start, goal, samples), field, objective, backward, robot_radius,
                      min_clearance + robot_radius)
    lo, hi = math.log(k_lo), math.log(k_hi)
    U = _log_grid(lo, hi, grid)
    with np.errstate(divide="ignore", invalid="ignore"):
        best_u, best_cost, evaluations = _minimise(cost, U, lo, hi, grid, starts, tol, diagonals)
        best_clearance = _best_clearance(cost, best_u, best_cost)
        _raise_if_infeasible(cost, U, best_u, best_cost, best_clearance, min_clearance, (k_lo, k_hi))
        k = cost.signed_k(best_u)
    return _optimised(cost, start, goal, k, best_clearance, evaluations)
