"""Path planning via the (2,3) chained form (section 11.5.3): z1 linear, z3 cubic, q(s) back through (11.23)/(11.52).

The geometric inputs follow from (11.24), and the path is the one of the parameterized inputs (11.48)-(11.51). The
singular case theta_i = theta_f is planned through a via point or with a full turn (Figs. 11.9).
Derivation: docs/planning.md#chained-planner
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.chained_form import (
    ORIGIN_11_23,
    ChainedOrigin,
    ChainedState,
    from_chained_arrays,
    origin_11_52,
    to_chained_relative,
)
from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, wrap_angle
from stack.core.trajectory import GeometricPath

Array = NDArray[np.float64]
Transform = Literal["11.52", "11.23"]
Singular = Literal["via_point", "full_turn"]

#: |theta_f - theta_i| below which the plan is singular [rad].
MIN_TURN = 1e-6
#: The automatic via point turns at least this much from theta_i [rad].
MIN_VIA_TURN = math.pi / 8


@dataclass(frozen=True)
class ChainedSegment:
    """One cubic plan in chained form, s in [0, 1]; `goal.theta` is the heading as used (maybe + 2 pi), unwrapped."""

    start: Pose2D
    goal: Pose2D
    origin: ChainedOrigin  # (11.52) reference, or all zero for (11.23)
    z_i: ChainedState
    z_f: ChainedState
    alpha_3: float
    beta_3: float

    @property
    def delta(self) -> float:
        """z1' = z1,f - z1,i = theta_f - theta_i."""
        return self.z_f.z1 - self.z_i.z1

    def chained(self, s: ArrayLike) -> tuple[Array, Array, Array]:
        """(z1, z2, z3) at s: z1 linear, z3 cubic, z2 = z3' / z1'."""
        s = np.asarray(s, dtype=np.float64)
        z1 = self.z_f.z1 * s - (s - 1.0) * self.z_i.z1
        z3 = (s**3 * self.z_f.z3 - (s - 1.0) ** 3 * self.z_i.z3 + self.alpha_3 * s**2 * (s - 1.0)
              + self.beta_3 * s * (s - 1.0) ** 2)
        return z1, self._dz3(s) / self.delta, z3

    def _dz3(self, s: Array) -> Array:
        return (3.0 * s**2 * self.z_f.z3 - 3.0 * (s - 1.0) ** 2 * self.z_i.z3 + self.alpha_3 * (3.0 * s**2 - 2.0 * s)
                + self.beta_3 * (3.0 * s**2 - 4.0 * s + 1.0))

    def _ddz3(self, s: Array) -> Array:
        return (6.0 * s * self.z_f.z3 - 6.0 * (s - 1.0) * self.z_i.z3 + self.alpha_3 * (6.0 * s - 2.0)
                + self.beta_3 * (6.0 * s - 4.0))

    def chained_inputs(self, s: ArrayLike) -> tuple[Array, Array]:
        """(v~1, v~2) = (z1', z2') = (Delta, z3'' / Delta)."""
        s = np.asarray(s, dtype=np.float64)
        return np.full_like(s, self.delta), self._ddz3(s) / self.delta

    def geometric_inputs(self, s: ArrayLike) -> tuple[Array, Array]:
        """(v~, w~) by (11.24): v~ = v~2 + z3 v~1, w~ = v~1."""
        s = np.asarray(s, dtype=np.float64)
        _, _, z3 = self.chained(s)
        v1, v2 = self.chained_inputs(s)
        return v2 + z3 * v1, v1

    def configuration(self, s: ArrayLike) -> tuple[Array, Array, Array]:
        """(x, y, theta) at s by the inverse of (11.52) (of (11.23) when the origin is zero), theta unwrapped."""
        return from_chained_arrays(*self.chained(s), self.origin)

    def sampled(self, s: ArrayLike) -> GeometricPath:
        s = np.asarray(s, dtype=np.float64)
        v, w = self.geometric_inputs(s)
        return GeometricPath(s, *self.configuration(s), v, w)


@dataclass(frozen=True)
class ChainedPath:
    """One segment (s in [0, 1]) or two through a via point (s in [0, 2], the second segment on [1, 2])."""

    start: Pose2D
    goal: Pose2D
    transform: Transform
    segments: tuple[ChainedSegment, ...]
    via: Pose2D | None = None  # the via point used for the singular case theta_i = theta_f
    full_turn: bool = False  # the singular case solved with theta_f + 2 pi

    @property
    def s_end(self) -> float:
        return float(len(self.segments))

    def _split(self, s: ArrayLike) -> tuple[Array, NDArray[np.intp]]:
        s = np.asarray(s, dtype=np.float64)
        index = np.clip(np.floor(s).astype(np.intp), 0, len(self.segments) - 1)
        return s - index, index

    def configuration(self, s: ArrayLike) -> tuple[Array, Array, Array]:
        """(x, y, theta) at s in [0, s_end], theta unwrapped."""
        local, index = self._split(s)
        out = [np.empty_like(local) for _ in range(3)]
        for i, seg in enumerate(self.segments):
            mask = index == i
            if mask.any():
                for o, a in zip(out, seg.configuration(local[mask]), strict=True):
                    o[mask] = a
        return out[0], out[1], out[2]

    def geometric_inputs(self, s: ArrayLike) -> tuple[Array, Array]:
        """(v~, w~) at s (at s = 1 with a via point: those at the start of the second segment)."""
        local, index = self._split(s)
        v, w = np.empty_like(local), np.empty_like(local)
        for i, seg in enumerate(self.segments):
            mask = index == i
            if mask.any():
                v[mask], w[mask] = seg.geometric_inputs(local[mask])
        return v, w

    def pose(self, s: float) -> Pose2D:
        x, y, theta = self.configuration(np.array([s]))
        return Pose2D(float(x[0]), float(y[0]), wrap_angle(float(theta[0])))

    def geometric(self, n: int = 201) -> GeometricPath:
        """The path sampled at n uniform values of s per segment (the via point once, with the second segment's
        inputs), theta continuous."""
        if n < 2:
            raise ValueError("need at least two samples per segment")
        local = np.linspace(0.0, 1.0, n)
        parts = [seg.sampled(local) for seg in self.segments]
        if len(parts) == 1:
            return parts[0]
        first, second = parts
        def cat(a: Array, b: Array) -> Array:
            return np.concatenate((a[:-1], b))
        return GeometricPath(cat(first.s, second.s + 1.0), cat(first.x, second.x), cat(first.y, second.y),
                             cat(first.theta, second.theta), cat(first.v, second.v), cat(first.w, second.w))


def _segment(start: Pose2D, goal: Pose2D, transform: Transform) -> ChainedSegment:
    """The cubic of the chained form from `start` to `goal` (goal.theta already the unwrapped heading to reach)."""
    origin = origin_11_52(start, goal.theta) if transform == "11.52" else ORIGIN_11_23
    z_i, z_f = to_chained_relative(start, origin), to_chained_relative(goal, origin)
    delta = z_f.z1 - z_i.z1
    alpha_3 = z_f.z2 * delta - 3.0 * z_f.z3
    beta_3 = z_i.z2 * delta + 3.0 * z_i.z3
    return ChainedSegment(start, goal, origin, z_i, z_f, alpha_3, beta_3)


def automatic_via_point(start: Pose2D, goal: Pose2D) -> Pose2D:
    """A via point for the singular case theta_i = theta_f (the chapter leaves the choice open).

    Halfway between the two positions. With (a, b) the goal position in the start frame, the via heading is
    theta_i + atan2(2 b sgn(a), |a|): about the heading that an S-shaped manoeuvre, forward for a goal ahead and
    backward for one behind, has halfway (a cubic Hermite lateral offset has slope 1.5 b / a there); never turned
    around (within pi/2 of theta_i), +-pi/2 for a purely lateral offset (parallel parking), and at least
    MIN_VIA_TURN away from theta_i (to the left for a goal straight ahead or behind).
    """
    rel = goal.relative_to(start)
    turn = math.atan2(2.0 * rel.y * (-1.0 if rel.x < 0.0 else 1.0), abs(rel.x)) if (rel.x, rel.y) != (0.0, 0.0) else 0.0
    if abs(turn) < MIN_VIA_TURN:
        turn = -MIN_VIA_TURN if turn < 0.0 else MIN_VIA_TURN
    return Pose2D((start.x + goal.x) / 2.0, (start.y + goal.y) / 2.0, wrap_angle(start.theta + turn))


def plan_chained(start: Pose2D, goal: Pose2D, *, transform: Transform = "11.52", singular: Singular = "via_point",
                 via: Pose2D | None = None, shortest_turn: bool = True, min_turn: float = MIN_TURN) -> ChainedPath:
    """The chained-form cubic path from `start` to `goal` (section 11.5.3), by (11.52) or (11.23).

    `singular` and `via` (default: `automatic_via_point`) only matter when |theta_f - theta_i| < min_turn.
    Raises PlanningError for non-finite input, an unknown option, start and goal that coincide (nothing to plan), or
    a via point that is itself singular (theta_v = theta_i or theta_v = theta_f).
    """
    if transform not in ("11.52", "11.23"):
        raise PlanningError(f"transform must be '11.52' or '11.23', got {transform!r}")
    if singular not in ("via_point", "full_turn"):
        raise PlanningError(f"singular must be 'via_point' or 'full_turn', got {singular!r}")
    values = (*start, *goal, *(via if via is not None else ()), min_turn)
    if not all(math.isfinite(v) for v in values) or not min_turn >= 0.0:
        raise PlanningError(f"non-finite start, goal, via point or min_turn: {values}")
    theta_f = start.theta + wrap_angle(goal.theta - start.theta) if shortest_turn else goal.theta
    if abs(theta_f - start.theta) >= max(min_turn, 1e-300):
        segment = _segment(start, Pose2D(goal.x, goal.y, theta_f), transform)
        return ChainedPath(start, goal, transform, (segment,))
    if start.distance_to(goal) == 0.0:
        raise PlanningError(f"start and goal coincide ({tuple(start)}): nothing to plan")
    if singular == "full_turn":
        segment = _segment(start, Pose2D(goal.x, goal.y, theta_f + 2.0 * math.pi), transform)
        return ChainedPath(start, goal, transform, (segment,), full_turn=True)
    via = automatic_via_point(start, goal) if via is None else via
    theta_v = start.theta + wrap_angle(via.theta - start.theta)
    theta_f = theta_v + wrap_angle(goal.theta - theta_v)
    if min(abs(theta_v - start.theta), abs(theta_f - theta_v)) < max(min_turn, 1e-300):
        raise PlanningError(f"the via point {tuple(via)} must have a heading other than theta_i = theta_f")
    via_used = Pose2D(via.x, via.y, theta_v)
    segments = (_segment(start, via_used, transform), _segment(via_used, Pose2D(goal.x, goal.y, theta_f), transform))
    return ChainedPath(start, goal, transform, segments, via=Pose2D(via.x, via.y, wrap_angle(via.theta)))

