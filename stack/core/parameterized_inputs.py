"""Planning via parameterized inputs on the (2,n) chained form (section 11.5.3, (11.48)-(11.51)), and for the unicycle.

Three classes of v~2 (polynomial, sinusoidal, piecewise constant), z(s) integrated in closed form, the coefficients
from the linear system (11.50) ((11.51) for n = 3); the unicycle through (11.23) or (11.52) and (11.24).
Derivation: docs/planning.md#parameterized-inputs
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.cartesian_polynomial import PlanningError
from stack.core.chained_form import ORIGIN_11_23, ChainedOrigin, from_chained_arrays, origin_11_52, to_chained_relative
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.trajectory import GeometricPath

Array = NDArray[np.float64]
InputClass = Literal["polynomial", "sinusoidal", "piecewise_constant"]
Transform = Literal["11.23", "11.52"]
INPUT_CLASSES: tuple[InputClass, ...] = ("polynomial", "sinusoidal", "piecewise_constant")
TRANSFORMS: tuple[Transform, ...] = ("11.23", "11.52")

_SINGULAR_HELP = ("Delta = z1,f - z1,i = 0 (for the unicycle: theta_f = theta_i), so D(Delta) in (11.50) is singular. "
                  "Plan through a via point q_v with theta_v != theta_i (two consecutive plans, q_i -> q_v -> q_f), "
                  "or replace theta_f by theta_f + 2 pi (z1,f + 2 pi, the same final configuration reached after a "
                  "full rotation), as in section 11.5.3.")


def _check_class(input_class: str) -> None:
    if input_class not in INPUT_CLASSES:
        raise ValueError(f"input_class must be one of {INPUT_CLASSES}, got {input_class!r}")


def _exp_remainder(x: Array, p: int) -> NDArray[np.complex128]:
    """e^(ix) - sum_{q<p} (ix)^q / q!, summed as its own series where |x| < 1 (no cancellation there)."""
    shape = np.shape(x)
    ix = 1j * np.asarray(x, dtype=np.float64).ravel()
    out = np.exp(ix)
    term = np.ones_like(ix)
    for q in range(p):  # subtract the first p terms of the series
        out -= term
        term = term * ix / (q + 1)
    small = np.abs(ix) < 1.0
    if np.any(small):
        t = term[small]  # (ix)^p / p! for the small ones
        series = np.zeros_like(t)
        for q in range(p, p + 20):  # |x| < 1: the tail after 20 terms is below 1 / 20!, far under the rounding
            series += t
            t = t * ix[small] / (q + 1)
        out[small] = series
    return out.reshape(shape)


def basis(input_class: InputClass, j: int, n: int, length: float, s: ArrayLike) -> Array:
    """f_j(s) of the class, j = 0..n-2, on [0, length]."""
    return basis_integral(input_class, j, 0, n, length, s)


def basis_integral(input_class: InputClass, j: int, p: int, n: int, length: float, s: ArrayLike) -> Array:
    """F_j^p(s): the p-fold integral from 0 of f_j (p = 0 gives f_j itself), exact."""
    _check_class(input_class)
    s = np.asarray(s, dtype=np.float64)
    if input_class == "polynomial":
        # int of t^j, p times: j! / (j+p)! s^(j+p); written so that (11.51) comes out bit for bit
        return s ** (j + p) * math.factorial(j) / math.factorial(j + p)
    if input_class == "sinusoidal":
        if j == 0:
            return s**p / math.factorial(p)
        a = j * math.pi / length
        # F^p of e^(i a t) = (e^(i a s) - sum_{q<p} (i a s)^q / q!) / (i a)^p; take the real part for cos(a t)
        return np.real(_exp_remainder(a * s, p) / (1j * a) ** p)
    h = length / (n - 1)
    lo, hi = j * h, (j + 1) * h
    if p == 0:
        inside = (s >= lo) & ((s < hi) | (j == n - 2))
        return inside.astype(np.float64)
    return (np.maximum(s - lo, 0.0) ** p - (0.0 if j == n - 2 else np.maximum(s - hi, 0.0) ** p)) / math.factorial(p)


def input_matrix(delta: float, n: int, input_class: InputClass = "polynomial") -> Array:
    """D(Delta) of (11.50), (n-1) x (n-1): D[k-2, j] = sgn(Delta)^(k-2) F_j^(k-1)(|Delta|), k = 2..n."""
    if n < 2:
        raise ValueError(f"the (2,n) chained form needs n >= 2, got {n}")
    sigma, length = math.copysign(1.0, delta), abs(delta)
    D = np.empty((n - 1, n - 1))
    for k in range(2, n + 1):
        for j in range(n - 1):
            D[k - 2, j] = sigma ** (k - 2) * float(basis_integral(input_class, j, k - 1, n, length, length))
    return D


def input_vector(z_i: ArrayLike, z_f: ArrayLike) -> Array:
    """d(z_i, z_f, Delta) of (11.50): d[k-2] = z_k,f - z_k,i - sum_{m=2..k-1} z_m,i Delta^(k-m) / (k-m)!."""
    zi, zf = np.asarray(z_i, dtype=np.float64), np.asarray(z_f, dtype=np.float64)
    delta = zf[0] - zi[0]
    n = len(zi)
    d = np.empty(n - 1)
    for k in range(2, n + 1):  # 1-based state index, as in the chapter
        value = zf[k - 1] - zi[k - 1]
        for m in range(k - 1, 1, -1):
            value -= zi[m - 1] * delta ** (k - m) / math.factorial(k - m)
        d[k - 2] = value
    return d


@dataclass(frozen=True)
class ChainedInputPlan:
    """A solved plan: v~1 = sgn(Delta) (11.48), v~2 = sum_j c_j f_j(s) (11.49), s in [0, |Delta|]."""

    z_i: tuple[float, ...]
    z_f: tuple[float, ...]
    input_class: InputClass
    coefficients: tuple[float, ...]  # c_0 .. c_{n-2}

    @property
    def n(self) -> int:
        return len(self.z_i)

    @property
    def delta(self) -> float:
        return self.z_f[0] - self.z_i[0]

    @property
    def sign(self) -> float:
        return math.copysign(1.0, self.delta)

    @property
    def s_f(self) -> float:
        return abs(self.delta)

    def inputs(self, s: ArrayLike) -> tuple[Array, Array]:
        """(v~1(s), v~2(s)), (11.48) and (11.49)."""
        s = np.asarray(s, dtype=np.float64)
        v2 = sum((c * basis(self.input_class, j, self.n, self.s_f, s) for j, c in enumerate(self.coefficients)),
                 np.zeros_like(s))
        return np.full_like(s, self.sign), v2

    def state(self, s: ArrayLike) -> Array:
        """z(s), shape (n,) + shape(s), integrated in closed form (docs/planning.md#parameterized-inputs)."""
        s = np.asarray(s, dtype=np.float64)
        sigma, length, n = self.sign, self.s_f, self.n
        z = np.empty((n, *s.shape))
        z[0] = self.z_i[0] + sigma * s
        for k in range(2, n + 1):
            free = sum((self.z_i[m - 1] * (sigma * s) ** (k - m) / math.factorial(k - m) for m in range(2, k + 1)),
                       np.zeros_like(s))
            forced = sum((c * basis_integral(self.input_class, j, k - 1, n, length, s)
                          for j, c in enumerate(self.coefficients)), np.zeros_like(s))
            z[k - 1] = free + sigma ** (k - 2) * forced
        return z


def plan_parameterized(z_i: ArrayLike, z_f: ArrayLike, input_class: InputClass = "polynomial") -> ChainedInputPlan:
    """Solve (11.50) D(Delta) c = d for the (2,n) chained form, n = len(z_i) >= 2, so that z(|Delta|) = z_f."""
    _check_class(input_class)
    zi = tuple(float(v) for v in np.asarray(z_i, dtype=np.float64).ravel())
    zf = tuple(float(v) for v in np.asarray(z_f, dtype=np.float64).ravel())
    if len(zi) != len(zf) or len(zi) < 2:
        raise ValueError(f"z_i and z_f must have the same length n >= 2, got {len(zi)} and {len(zf)}")
    if not all(math.isfinite(v) for v in (*zi, *zf)):
        raise PlanningError(f"non-finite z_i or z_f: {zi}, {zf}")
    delta = zf[0] - zi[0]
    if delta == 0.0:
        raise PlanningError(_SINGULAR_HELP)
    D = input_matrix(delta, len(zi), input_class)
    d = input_vector(zi, zf)
    try:
        c = np.linalg.solve(D, d)
    except np.linalg.LinAlgError as exc:
        raise PlanningError(f"D(Delta) is numerically singular for Delta = {delta!r}. {_SINGULAR_HELP}") from exc
    if not np.all(np.isfinite(c)):
        raise PlanningError(f"Delta = {delta!r} is too small: the coefficients overflow. {_SINGULAR_HELP}")
    return ChainedInputPlan(zi, zf, input_class, tuple(float(v) for v in c))


def chained_endpoints(start: Pose2D, goal: Pose2D, transform: Transform = "11.52"
                      ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(z_i, z_f) of the unicycle through (11.23) or (11.52), with the angles exactly as given."""
    origin = _origin(start, goal, transform)
    return to_chained_relative(start, origin), to_chained_relative(goal, origin)


def _origin(start: Pose2D, goal: Pose2D, transform: Transform) -> ChainedOrigin:
    if transform == "11.23":
        return ORIGIN_11_23
    if transform == "11.52":
        return origin_11_52(start, goal.theta)
    raise ValueError(f"transform must be one of {TRANSFORMS}, got {transform!r}")


@dataclass(frozen=True)
class UnicycleInputPlan:
    """A unicycle path from parameterized inputs on the (2,3) chained form, s in [0, |Delta|].

    `goal.theta` is the goal heading as used (theta_i + the turn actually made, not wrapped).
    """

    start: Pose2D
    goal: Pose2D
    transform: Transform
    chained: ChainedInputPlan

    def poses(self, s: ArrayLike) -> tuple[Array, Array, Array]:
        """(x(s), y(s), theta(s)) by the inverse of (11.23) or (11.52); theta continuous (not wrapped)."""
        z1, z2, z3 = self.chained.state(s)
        return from_chained_arrays(z1, z2, z3, _origin(self.start, self.goal, self.transform))

    def geometric_inputs(self, s: ArrayLike) -> tuple[Array, Array]:
        """(v~(s), w~(s)) by the inverse input change (11.24): v~ = v~2 + z3 v~1, w~ = v~1 (same for (11.52))."""
        v1, v2 = self.chained.inputs(s)
        z3 = self.chained.state(s)[2]
        return v2 + z3 * v1, v1

    def geometric(self, n: int = 201) -> GeometricPath:
        """The path sampled at n uniform values of s in [0, |Delta|]."""
        s = np.linspace(0.0, self.chained.s_f, n)
        z1, z2, z3 = self.chained.state(s)
        x, y, theta = from_chained_arrays(z1, z2, z3, _origin(self.start, self.goal, self.transform))
        v1, v2 = self.chained.inputs(s)
        return GeometricPath(s, x, y, theta, v2 + z3 * v1, v1)  # (11.24)


def plan_unicycle_parameterized(start: Pose2D, goal: Pose2D, transform: Transform = "11.52",
                                input_class: InputClass = "polynomial", shortest_turn: bool = True
                                ) -> UnicycleInputPlan:
    """Plan start -> goal with parameterized inputs (11.48)(11.49), or an alternative class, on the (2,3) chained form.

    With `shortest_turn` (default) the goal heading is taken as theta_i + wrap(theta_f - theta_i), the shorter turn;
    with shortest_turn=False theta_f is used as given, so theta_f + 2 pi asks for a full turn (the chapter's way round
    the singular case). Raises PlanningError when the turn is zero (Delta = 0), saying what to do instead.
    """
    if shortest_turn:
        goal = Pose2D(goal.x, goal.y, start.theta + wrap_angle(goal.theta - start.theta))
    z_i, z_f = chained_endpoints(start, goal, transform)
    try:
        chained = plan_parameterized(z_i, z_f, input_class)
    except PlanningError as exc:
        hint = " (with shortest_turn=False, so that theta_f + 2 pi is kept)" if shortest_turn else ""
        raise PlanningError(f"{exc}{hint}") from exc
    return UnicycleInputPlan(start, goal, transform, chained)


def parameterized_path(start: Pose2D, goal: Pose2D, transform: Transform = "11.52",
                       input_class: InputClass = "polynomial", samples: int = 201,
                       shortest_turn: bool = True) -> GeometricPath:
    """The GeometricPath of `plan_unicycle_parameterized`, sampled at `samples` uniform values of s in [0, |Delta|]."""
    return plan_unicycle_parameterized(start, goal, transform, input_class, shortest_turn).geometric(samples)
