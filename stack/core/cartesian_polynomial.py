"""Path planning with cubic Cartesian polynomials (section 11.5.3) and the flat outputs (11.45)-(11.47).

x(s) = s^3 x_f - (s-1)^3 x_i + alpha_x s^2 (s-1) + beta_x s (s-1)^2, same for y, s in [0, 1], with boundary conditions
x'(0) = k_i cos(theta_i), x'(1) = k_f cos(theta_f) (and sin for y), k_i, k_f nonzero and of the same sign. Then
alpha = [k_f cos(theta_f) - 3 x_f, k_f sin(theta_f) - 3 y_f],
beta = [k_i cos(theta_i) + 3 x_i, k_i sin(theta_i) + 3 y_i].
Orientation from (11.45): theta(s) = Atan2(y', x') + k pi (k = 1 backward); geometric inputs
v~(s) = +-sqrt(x'^2 + y'^2) (11.46) and w~(s) = (y'' x' - x'' y') / (x'^2 + y'^2) (11.47).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.core.geometry import Pose2D
from stack.core.trajectory import GeometricPath


class PlanningError(ValueError):
    """The request cannot be planned (degenerate geometry, bad parameters); the message says why."""


@dataclass(frozen=True)
class CubicPath:
    start: Pose2D
    goal: Pose2D
    k_i: float
    k_f: float
    alpha: tuple[float, float]
    beta: tuple[float, float]

    @property
    def backward(self) -> bool:
        return self.k_i < 0

    def position(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.asarray(s, dtype=np.float64)
        a = s**3
        b = -((s - 1.0) ** 3)
        c = s**2 * (s - 1.0)
        d = s * (s - 1.0) ** 2
        x = a * self.goal.x + b * self.start.x + c * self.alpha[0] + d * self.beta[0]
        y = a * self.goal.y + b * self.start.y + c * self.alpha[1] + d * self.beta[1]
        return x, y

    def derivatives(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """(x', y', x'', y'') with respect to s."""
        s = np.asarray(s, dtype=np.float64)
        da, db = 3 * s**2, -3 * (s - 1.0) ** 2
        dc, dd = 3 * s**2 - 2 * s, 3 * s**2 - 4 * s + 1
        dda, ddb, ddc, ddd = 6 * s, -6 * (s - 1.0), 6 * s - 2, 6 * s - 4
        dx = da * self.goal.x + db * self.start.x + dc * self.alpha[0] + dd * self.beta[0]
        dy = da * self.goal.y + db * self.start.y + dc * self.alpha[1] + dd * self.beta[1]
        ddx = dda * self.goal.x + ddb * self.start.x + ddc * self.alpha[0] + ddd * self.beta[0]
        ddy = dda * self.goal.y + ddb * self.start.y + ddc * self.alpha[1] + ddd * self.beta[1]
        return dx, dy, ddx, ddy

    def orientation(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(11.45), wrapped to (-pi, pi]."""
        dx, dy, _, _ = self.derivatives(s)
        theta = np.arctan2(dy, dx) + (math.pi if self.backward else 0.0)
        return np.angle(np.exp(1j * theta))

    def geometric_inputs(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(v~(s), w~(s)) from (11.46), (11.47); sign of v~ negative for backward motion."""
        dx, dy, ddx, ddy = self.derivatives(s)
        speed2 = dx * dx + dy * dy
        v = np.sqrt(speed2) * (-1.0 if self.backward else 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(speed2 > 0, (ddy * dx - ddx * dy) / speed2, 0.0)
        return v, w

    def geometric(self, n: int = 201) -> GeometricPath:
        """The path sampled at n uniform values of s in [0, 1], theta continuous (unwrapped)."""
        s = np.linspace(0.0, 1.0, n)
        x, y = self.position(s)
        v, w = self.geometric_inputs(s)
        return GeometricPath(s, x, y, np.unwrap(self.orientation(s)), v, w)

    def sample(self, n: int) -> list[Pose2D]:
        s = np.linspace(0.0, 1.0, n)
        x, y = self.position(s)
        theta = self.orientation(s)
        return [Pose2D(float(a), float(b), float(c)) for a, b, c in zip(x, y, theta, strict=True)]

    def length(self, n: int = 1001) -> float:
        x, y = self.position(np.linspace(0.0, 1.0, n))
        return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def plan_cubic(start: Pose2D, goal: Pose2D, k_i: float, k_f: float | None = None) -> CubicPath:
    """The cubic Cartesian path from `start` to `goal` (section 11.5.3); k > 0 forward, k < 0 backward."""
    k_f = k_i if k_f is None else k_f
    values = (*start, *goal, k_i, k_f)
    if not all(math.isfinite(v) for v in values):
        raise PlanningError(f"non-finite start, goal or k: {values}")
    if k_i == 0 or k_f == 0 or (k_i > 0) != (k_f > 0):
        raise PlanningError(f"k_i and k_f must be nonzero and of the same sign, got {k_i}, {k_f}")
    alpha = (k_f * math.cos(goal.theta) - 3 * goal.x, k_f * math.sin(goal.theta) - 3 * goal.y)
    beta = (k_i * math.cos(start.theta) + 3 * start.x, k_i * math.sin(start.theta) + 3 * start.y)
    return CubicPath(start, goal, k_i, k_f, alpha, beta)
