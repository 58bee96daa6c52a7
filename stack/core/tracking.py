"""Trajectory tracking controllers of section 11.6.1: approximate linearization and nonlinear control.

Both act on the tracking error e1, e2, e3 through the input transformation (11.62), (11.63): (11.66)(11.67) with the
gains (11.69), for persistent references only; (11.71)(11.72), convergent unless v_d and w_d both vanish.
Derivation: docs/control.md#tracking
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from stack.core.flat_outputs import PlanningError
from stack.core.geometry import Pose2D, Twist2D, wrap_angle
from stack.core.reference import Reference, RefSample


class NonPersistentReferenceError(PlanningError):
    """The reference is not persistent (|v_d| < v_bar somewhere): the approximate linearization (11.69) cannot track
    it, because k2 = (a^2 - w_d^2) / v_d diverges as v_d -> 0."""


class TrackingError(NamedTuple):
    e1: float  # along the robot's heading [m]
    e2: float  # to the robot's left [m]
    e3: float  # theta_d - theta, in (-pi, pi] [rad]


def tracking_error(pose: Pose2D, desired: Pose2D) -> TrackingError:
    """e = R(theta)^T (p_d - p), e3 = wrap(theta_d - theta): the error vector defined before (11.61)."""
    e1, e2, e3 = desired.relative_to(pose)
    return TrackingError(e1, e2, e3)


def _sinc(x: float) -> float:
    """sin(x) / x, equal to 1 at x = 0."""
    return 1.0 - x * x / 6.0 if abs(x) < 1e-4 else math.sin(x) / x


def _check_positive(**values: float) -> None:
    bad = [f"{name}={value!r}" for name, value in values.items() if not (math.isfinite(value) and value > 0.0)]
    if bad:
        raise ValueError(f"tracking gains must be finite and > 0: {', '.join(bad)}")


@dataclass(frozen=True)
class LinearizationGains:
    """Gains of (11.66), (11.67) from (11.69), given the damping zeta and natural frequency a [rad/s].

    The chapter takes zeta in (0, 1) (a complex pair); any zeta > 0 keeps the three eigenvalues in the left half plane
    (zeta >= 1 makes them real). Defaults are Fig. 11.14's: zeta = 0.7, a = 1. `v_bar` [m/s] is the persistency bound
    (the chapter's v-bar): a sample with |v_d| < v_bar is refused.
    """

    zeta: float = 0.7
    a: float = 1.0
    v_bar: float = 0.05

    def __post_init__(self) -> None:
        _check_positive(zeta=self.zeta, a=self.a, v_bar=self.v_bar)

    @property
    def k1(self) -> float:
        return 2.0 * self.zeta * self.a  # (11.69)

    @property
    def k3(self) -> float:
        return 2.0 * self.zeta * self.a  # (11.69)

    def k2(self, v_d: float, w_d: float) -> float:
        """(a^2 - w_d^2) / v_d (11.69); refuses |v_d| < v_bar."""
        if not abs(v_d) >= self.v_bar:
            raise NonPersistentReferenceError(
                f"approximate linearization needs a persistent reference, |v_d| >= v_bar = {self.v_bar} m/s, but "
                f"v_d = {v_d} m/s: k2 = (a^2 - w_d^2) / v_d of (11.69) diverges as v_d -> 0 (use the nonlinear "
                f"controller (11.71), (11.72) for references that stop or turn on the spot)")
        return (self.a * self.a - w_d * w_d) / v_d


@dataclass(frozen=True)
class NonlinearGains:
    """Gains of (11.71), (11.72): k1 = k3 = 2 zeta a from (11.69) and a constant k2 > 0 (Fig. 11.15: 0.7, 1, 1)."""

    zeta: float = 0.7
    a: float = 1.0
    k2: float = 1.0

    def __post_init__(self) -> None:
        _check_positive(zeta=self.zeta, a=self.a, k2=self.k2)

    @property
    def k1(self) -> float:
        return 2.0 * self.zeta * self.a

    @property
    def k3(self) -> float:
        return 2.0 * self.zeta * self.a


class TrackingController(Protocol):
    def control(self, t: float, pose: Pose2D, ref: RefSample) -> Twist2D: ...


def _twist(ref: RefSample, e3: float, u1: float, u2: float) -> Twist2D:
    return Twist2D(ref.v * math.cos(e3) - u1, ref.w - u2)  # (11.62), (11.63)


@dataclass(frozen=True)
class ApproximateLinearization:
    """Tracking by approximate linearization: (11.66), (11.67) with the gains (11.69), inputs by (11.62), (11.63).

    Asymptotically stable for constant (v_d, w_d) (circle, line) and small enough initial errors; no guarantee for
    general time-varying references (the linearized system (11.68) is then time-varying).
    """

    gains: LinearizationGains = LinearizationGains()

    def control(self, t: float, pose: Pose2D, ref: RefSample) -> Twist2D:
        """The commanded twist; raises NonPersistentReferenceError when |v_d| < v_bar."""
        g = self.gains
        k2 = g.k2(ref.v, ref.w)
        e1, e2, e3 = tracking_error(pose, ref.pose)
        u1 = -g.k1 * e1  # (11.66)
        u2 = -k2 * e2 - g.k3 * e3  # (11.67)
        return _twist(ref, e3, u1, u2)

    def check_reference(self, reference: Reference, duration: float, dt: float = 0.01, t0: float = 0.0) -> None:
        """Refuse (NonPersistentReferenceError) a reference with |v_d| < v_bar at any sample of [t0, t0 + duration].

        Sampled every `dt` (and at both ends), so that a motion inversion (not allowed by (11.69)) that no sample
        catches near v_d = 0 is still refused: it shows between two samples either as a change of sign of v_d (a
        planner trajectory through a cusp) or, for a reference whose k is fixed (11.58), as theta_d turning by more than
        3 pi / 4 beyond the rotation that w_d accounts for (the tangent reverses, theta_d flips by pi).
        """
        if not (duration >= 0.0 and dt > 0.0):
            raise ValueError("duration must be >= 0 and dt > 0")
        n = max(1, math.ceil(duration / dt))
        previous: tuple[float, RefSample] | None = None
        for i in range(n + 1):
            t = t0 + min(i * dt, duration)
            ref = reference.sample(t)
            if not abs(ref.v) >= self.gains.v_bar:
                raise NonPersistentReferenceError(
                    f"the reference is not persistent: v_d({t:.3f} s) = {ref.v} m/s, |v_d| < v_bar = "
                    f"{self.gains.v_bar} m/s; k2 of (11.69) diverges as v_d -> 0 (use the nonlinear controller "
                    "(11.71), (11.72))")
            if previous is not None:
                t_prev, prev = previous
                turn = wrap_angle(ref.theta_d - prev.theta_d - 0.5 * (ref.w + prev.w) * (t - t_prev))
                if (ref.v > 0.0) != (prev.v > 0.0) or abs(turn) > 0.75 * math.pi:
                    raise NonPersistentReferenceError(
                        f"the reference reverses its motion between t = {t_prev:.3f} s and {t:.3f} s: not allowed "
                        "for approximate linearization (11.69)")
            previous = (t, ref)


@dataclass(frozen=True)
class NonlinearTracking:
    """Nonlinear tracking (11.71), (11.72), inputs by (11.62), (11.63); globally convergent for references whose
    v_d and w_d (bounded, with bounded derivatives) do not both tend to zero."""

    gains: NonlinearGains = NonlinearGains()

    def control(self, t: float, pose: Pose2D, ref: RefSample) -> Twist2D:
        g = self.gains
        e1, e2, e3 = tracking_error(pose, ref.pose)
        u1 = -g.k1 * e1  # (11.71)
        u2 = -g.k2 * ref.v * _sinc(e3) * e2 - g.k3 * e3  # (11.72)
        return _twist(ref, e3, u1, u2)


def closed_loop(controller: TrackingController, reference: Reference) -> Callable[[float, Pose2D], Twist2D]:
    """(t, pose) -> twist: the controller fed with the reference sampled at t (for `stack.core.simulate.simulate`)."""
    return lambda t, pose: controller.control(t, pose, reference.sample(t))
