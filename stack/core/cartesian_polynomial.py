"""Path planning with cubic Cartesian polynomials (section 11.5.3), using the flat outputs (11.45)-(11.47).

x(s) = s^3 x_f - (s-1)^3 x_i + alpha_x s^2 (s-1) + beta_x s (s-1)^2, the same for y, s in [0, 1], v~(0) = k_i,
v~(1) = k_f of one sign; stationary points become cusps, and an odd number of motion inversions is refused.
Derivation: docs/planning.md#cartesian-polynomial
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from stack.core.flat_outputs import STATIONARY_TOL, PlanningError, flat_path, geometric_inputs, orientation
from stack.core.geometry import Pose2D
from stack.core.trajectory import GeometricPath

__all__ = ["CubicPath", "PlanningError", "plan_cubic"]


@dataclass(frozen=True)
class CubicPath:
    start: Pose2D
    goal: Pose2D
    k_i: float
    k_f: float
    alpha: tuple[float, float]
    beta: tuple[float, float]
    stationary: tuple[float, ...] = ()  # values of s in (0, 1) where x' = y' = 0 (cusps), usually none

    @property
    def backward(self) -> bool:
        return self.k_i < 0

    @cached_property
    def _coefficients(self) -> tuple[tuple[float, float, float, float], ...]:
        """(a3, a2, a1, a0) of x(s) and of y(s) = a3 s^3 + a2 s^2 + a1 s + a0, expanding the cubic of the docstring."""
        out = []
        for p0, p1, a, b in ((self.start.x, self.goal.x, self.alpha[0], self.beta[0]),
                             (self.start.y, self.goal.y, self.alpha[1], self.beta[1])):
            out.append((p1 - p0 + a + b, 3.0 * p0 - a - 2.0 * b, -3.0 * p0 + b, p0))
        return tuple(out)

    def position(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.asarray(s, dtype=np.float64)
        (a3, a2, a1, a0), (b3, b2, b1, b0) = self._coefficients
        return ((a3 * s + a2) * s + a1) * s + a0, ((b3 * s + b2) * s + b1) * s + b0

    def derivatives(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """(x', y', x'', y'') with respect to s."""
        s = np.asarray(s, dtype=np.float64)
        (a3, a2, a1, _), (b3, b2, b1, _) = self._coefficients
        return ((3.0 * a3 * s + 2.0 * a2) * s + a1, (3.0 * b3 * s + 2.0 * b2) * s + b1,
                6.0 * a3 * s + 2.0 * a2, 6.0 * b3 * s + 2.0 * b2)

    def third_derivatives(self) -> tuple[float, float]:
        """(x''', y'''), constant for a cubic."""
        return 6.0 * self._coefficients[0][0], 6.0 * self._coefficients[1][0]

    def orientation(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(11.45) pointwise, in (-pi, pi] (at a cusp of the path use `geometric`, which takes it by continuity)."""
        dx, dy, _, _ = self.derivatives(s)
        return orientation(dx, dy, 1 if self.backward else 0)

    def geometric_inputs(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(v~(s), w~(s)) from (11.46), (11.47) pointwise; sign of v~ negative for backward motion."""
        return geometric_inputs(*self.derivatives(s), 1 if self.backward else 0)

    def geometric(self, n: int = 201) -> GeometricPath:
        """The path sampled at n uniform values of s in [0, 1] plus its cusps, theta continuous (flat_outputs)."""
        s = np.linspace(0.0, 1.0, n)
        if self.stationary:
            s = np.union1d(s, self.stationary)
        x, y = self.position(s)
        dddx, dddy = self.third_derivatives()
        return flat_path(s, x, y, *self.derivatives(s), 1 if self.backward else 0, dddx=dddx, dddy=dddy,
                         infer_cusps=False)

    def sample(self, n: int) -> list[Pose2D]:
        path = self.geometric(n)
        poses = path.poses()
        if len(poses) == n:
            return poses
        keep = np.isin(path.s, np.linspace(0.0, 1.0, n))
        return [p for p, k in zip(poses, keep, strict=True) if k]

    def length(self, n: int = 1001) -> float:
        x, y = self.position(np.linspace(0.0, 1.0, n))
        return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def _real_roots(A: float, B: float, C: float) -> list[float]:
    """Real roots in (0, 1) of A s^2 + B s + C (none for the zero polynomial)."""
    if A == 0.0:
        return [-C / B] if B != 0.0 and 0.0 < -C / B < 1.0 else []
    disc = B * B - 4.0 * A * C
    if disc < 0.0:
        # a double root perturbed by rounding still counts: keep the vertex when the discriminant is tiny
        return [-B / (2.0 * A)] if disc >= -1e-12 * B * B and 0.0 < -B / (2.0 * A) < 1.0 else []
    q = -0.5 * (B + math.copysign(math.sqrt(disc), B))  # the numerically stable pair q / A, C / q
    roots = [q / A] + ([C / q] if q != 0.0 else [])
    return [r for r in roots if 0.0 < r < 1.0]


def _stationary_points(path: CubicPath) -> tuple[list[float], int]:
    """The s in (0, 1) where x'(s) = y'(s) = 0 (common roots of two quadratics), and how many reverse the motion."""
    (a3, a2, a1, _), (b3, b2, b1, _) = path._coefficients
    quadratics = ((3.0 * a3, 2.0 * a2, a1), (3.0 * b3, 2.0 * b2, b1))  # x'(s), y'(s) = A s^2 + B s + C

    def tangent(s: float) -> tuple[float, float]:
        (A, B, C), (D, E, F) = quadratics
        return (A * s + B) * s + C, (D * s + E) * s + F

    def speed(s: float) -> float:
        return math.hypot(*tangent(s))

    def dot(s: float, u: float) -> float:
        (ux, uy), (wx, wy) = tangent(s), tangent(u)
        return ux * wx + uy * wy

    peak = max(speed(i / 16.0) for i in range(17))  # coarse, but enough for a tolerance
    candidates = sorted(r for A, B, C in quadratics for r in _real_roots(A, B, C))
    found: list[float] = []
    for r in candidates:
        if speed(r) <= 0.1 * STATIONARY_TOL * peak and not any(abs(r - f) < 1e-6 for f in found):
            found.append(r)
    reversals = 0
    for r in found:
        eps = 1e-3 * min(r, 1.0 - r, 1.0)
        reversals += int(dot(r - eps, r + eps) < 0.0)
    return found, reversals


def plan_cubic(start: Pose2D, goal: Pose2D, k_i: float, k_f: float | None = None) -> CubicPath:
    """The cubic Cartesian path from `start` to `goal` (section 11.5.3); k > 0 forward, k < 0 backward.

    k_f defaults to k_i. Raises PlanningError for non-finite input, k_i, k_f zero or of opposite signs, or a path
    that would arrive with the other kind of motion (an odd number of motion inversions, see the module docstring).
    """
    k_f = k_i if k_f is None else k_f
    values = (*start, *goal, k_i, k_f)
    if not all(math.isfinite(v) for v in values):
        raise PlanningError(f"non-finite start, goal or k: {values}")
    if k_i == 0 or k_f == 0 or (k_i > 0) != (k_f > 0):
        raise PlanningError(f"k_i and k_f must be nonzero and of the same sign, got {k_i}, {k_f}")
    alpha = (k_f * math.cos(goal.theta) - 3 * goal.x, k_f * math.sin(goal.theta) - 3 * goal.y)
    beta = (k_i * math.cos(start.theta) + 3 * start.x, k_i * math.sin(start.theta) + 3 * start.y)
    path = CubicPath(start, goal, k_i, k_f, alpha, beta)
    found, reversals = _stationary_points(path)
    if reversals % 2:
        raise PlanningError(
            f"the cubic path from {tuple(start)} to {tuple(goal)} reverses its direction of motion {reversals} time(s) "
            "and would arrive with orientation theta_f + pi (e.g. a reorientation by pi, or a goal on the start's "
            "sagittal axis facing the other way): use the chained-form planner")
    return CubicPath(start, goal, k_i, k_f, alpha, beta, tuple(found)) if found else path
